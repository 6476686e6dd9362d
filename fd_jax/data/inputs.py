"""The input view I0: image, depth, intrinsics and optional ground truth, preprocessed.

  Preprocessing: centre-crop to multiples of `crop_multiple` (1 = none; the published
  recipe uses 64), resize to the working size, intrinsics following every step. The
  working size is `input.width` x `input.height`; 0 (the default) means the image's own
  size after the crop (one side 0: that side follows the aspect ratio), shrunk so that
  its longer side is at most `input.max_side` (0 = no cap). The embedded synthetic room
  has no size of its own: it is rendered at `synthetic_width` x `synthetic_height`.
  Refused with a UserError naming the file: images, depth maps and working sizes under
  `MIN_SIDE_PX` a side, and a resize that changes the cropped image's aspect ratio by
  more than `MAX_ASPECT_CHANGE` (unless `input.allow_aspect_change`); depth values are
  checked by `fd_jax.data.readers.load_depth` and `validate_depth`.
  Output `InputView`: image float32 [h, w, 3] in [0, 1], depth float32 [h, w] metres
  or None, camera at the world origin (identity viewmat), ground truth
  {schedule.Pose: image [h, w, 3]} when known (the synthetic room, a dataset), a name,
  and what set the intrinsics (`intrinsics_source`, one of INTRINSICS_SOURCES, with a
  one-line `intrinsics_detail`).
  Intrinsics of an image file: `input.fx/fy` or `input.hfov_deg` when given ("config");
  else, with `input.exif`, the focal length in the file's EXIF tags (`fd_jax.data.exif`:
  "exif_focal_sensor" or "exif_35mm"); else `input.default_hfov_deg` ("default"). The
  principal point is `input.cx/cy`, else the image centre.
"""

from __future__ import annotations

import dataclasses
import math
import os

import cv2
import numpy as np

from fd_jax.data import exif as exif_lib
from fd_jax.data import readers
from fd_jax.data import replica, synthetic
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["InputView", "load_input", "dataset_camera", "preprocess", "validate_depth",
           "check_image_size", "check_working_size", "check_aspect_change", "working_size",
           "MIN_SIDE_PX", "MAX_ASPECT_CHANGE", "INTRINSICS_SOURCES"]

MIN_SIDE_PX = 32  # Smallest image / depth / working side: 4 tiles of 8 px.
MAX_ASPECT_CHANGE = 1.5  # Largest stretch of the aspect ratio that resizing may apply.
MAX_HFOV_DEG = 170.0  # Widest horizontal field of view accepted (a pinhole camera).
# What set the intrinsics of an InputView: the config (fx/fy or hfov_deg), the image's
# EXIF (35 mm equivalent, or focal length and sensor size), input.default_hfov_deg, a
# Replica-layout dataset's (scaled) intrinsics, the synthetic room's camera.
INTRINSICS_SOURCES = ("config", "exif_35mm", "exif_focal_sensor", "default", "dataset",
                      "synthetic")


@dataclasses.dataclass
class InputView:
  image: np.ndarray
  depth: np.ndarray | None
  camera: camera_lib.Camera
  name: str
  ground_truth: dict = dataclasses.field(default_factory=dict)
  intrinsics_source: str = "config"  # One of INTRINSICS_SOURCES.
  intrinsics_detail: str = ""  # Which values gave them, e.g. "FocalLengthIn35mmFilm 28 mm".


def check_image_size(shape, what: str) -> None:
  """Images must be at least MIN_SIDE_PX on each side."""
  h, w = shape[:2]
  if min(h, w) < MIN_SIDE_PX:
    raise UserError(f"{what} is {w}x{h}; images must be at least {MIN_SIDE_PX} px a side")


def check_working_size(cfg) -> tuple[int, int]:
  """(width, height) of `config.input` as given: 0 (the image's own) or at least
  MIN_SIDE_PX; also checks `max_side` and `crop_multiple`."""
  sizes = {}
  for k in ("width", "height", "max_side"):
    v = getattr(cfg, k)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or (
        v != 0 and v < MIN_SIDE_PX):
      what = "the longest working side" if k == "max_side" else "the working size"
      raise UserError(f"input.{k}={v!r}: {what} must be 0 (the image's own) or at least "
                      f"{MIN_SIDE_PX} px")
    sizes[k] = int(v)
  if int(cfg.crop_multiple) < 1:
    raise UserError(f"input.crop_multiple={cfg.crop_multiple} must be 1 or more")
  return sizes["width"], sizes["height"]


def working_size(cfg, size) -> tuple[int, int]:
  """The working (width, height) for an image of `size` = (w, h) before the crop.

  Both `input.width` and `input.height` given: those. Otherwise the cropped image's own
  size (a single given side sets the scale, the other follows the aspect ratio), then
  shrunk to `input.max_side` on its longer side when that is smaller (with a note).
  """
  width, height = check_working_size(cfg)
  if width and height:
    return width, height
  w, h = _cropped_size(size, int(cfg.crop_multiple))
  if width or height:
    s = width / w if width else height / h
    w, h = max(MIN_SIDE_PX, round(w * s)), max(MIN_SIDE_PX, round(h * s))
  cap = int(cfg.max_side)
  if cap and max(w, h) > cap:
    s = cap / max(w, h)
    nw, nh = max(MIN_SIDE_PX, round(w * s)), max(MIN_SIDE_PX, round(h * s))
    print(f"note: the {w}x{h} input is worked on at {nw}x{nh} (input.max_side={cap}; set "
          "--config.input.max_side=0 for the full size)")
    w, h = nw, nh
  return int(w), int(h)


def check_aspect_change(size, cfg, what: str) -> None:
  """Refuses resizing a `size` = (w, h) image (after the centre crop) to the working
  size when that stretches its aspect ratio by more than MAX_ASPECT_CHANGE, unless
  `input.allow_aspect_change`."""
  if not (cfg.width and cfg.height):
    return  # the working size follows the image's aspect ratio
  w, h = _cropped_size(size, int(cfg.crop_multiple))
  change = (w / h) / (cfg.width / cfg.height)
  change = max(change, 1.0 / change)
  if change > MAX_ASPECT_CHANGE and not cfg.allow_aspect_change:
    raise UserError(
        f"{what} is {size[0]}x{size[1]} (cropped to {w}x{h}, aspect {w / h:.3g}); resizing it "
        f"to the working size {cfg.width}x{cfg.height} (aspect {cfg.width / cfg.height:.3g}) "
        f"would stretch it {change:.2f}x, over the {MAX_ASPECT_CHANGE}x limit: set "
        "input.width/height to the image's aspect, or input.allow_aspect_change=True")


def _cropped_size(size, multiple: int):
  w, h = size
  m = max(int(multiple), 1)
  return (w // m) * m or w, (h // m) * m or h


def validate_depth(depth: np.ndarray, shape, what: str) -> np.ndarray:
  if depth.shape != tuple(shape):
    hint = (f" ({depth.shape[1]}x{depth.shape[0]}: under {MIN_SIDE_PX} px a side, not a "
            "depth map of the image)" if depth.ndim == 2 and min(depth.shape) < MIN_SIDE_PX
            else "")
    raise UserError(f"{what} has shape {depth.shape} but the image is {tuple(shape)}{hint}; "
                    "they must match")
  bad = ~np.isfinite(depth) | (depth <= 0)
  if bad.any():
    raise UserError(f"{what} has {int(bad.sum())} NaN, infinite, zero or negative values; "
                    "depth must be positive metres everywhere")
  return depth.astype(np.float32)


def _read_depth(path: str, png_scale: float, shape):
  """The validated depth file at `path` matching an image of `shape`, or None if no path."""
  if not path:
    return None
  return validate_depth(readers.load_depth(path, png_scale=png_scale), shape, f"depth {path}")


def preprocess(image, depth, cam: camera_lib.Camera, *, crop_multiple: int, width: int,
               height: int):
  """Centre crop to multiples, resize to width x height; returns (image, depth, camera)."""
  h, w = image.shape[:2]
  cw, ch = _cropped_size((w, h), crop_multiple)
  top, left = (h - ch) // 2, (w - cw) // 2
  image = image[top:top + ch, left:left + cw]
  cam = camera_lib.crop(cam, left, top, cw, ch)
  if depth is not None:
    depth = depth[top:top + ch, left:left + cw]
  if (cw, ch) != (width, height):
    interp = cv2.INTER_AREA if width < cw else cv2.INTER_LINEAR
    image = cv2.resize(image, (width, height), interpolation=interp)
    if depth is not None:
      depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    cam = camera_lib.resize(cam, width, height)
  return np.clip(image, 0.0, 1.0).astype(np.float32), depth, cam


def _hfov_deg(fx: float, width: int) -> float:
  return math.degrees(2 * math.atan(width / (2 * fx)))


def _focal(cfg, width: int, height: int, image_path: str):
  """(fx, source, detail): from the config, the EXIF of `image_path`, or the default."""
  if cfg.hfov_deg:
    if cfg.fx:
      raise UserError("give either input.fx/fy or input.hfov_deg, not both")
    return (camera_lib.fx_from_hfov(float(cfg.hfov_deg), width), "config",
            f"input.hfov_deg {float(cfg.hfov_deg):g}")
  if cfg.fx:
    return float(cfg.fx), "config", "input.fx/fy"
  sensor = float(cfg.sensor_width_mm)
  if not (math.isfinite(sensor) and sensor >= 0):
    raise UserError(f"input.sensor_width_mm={cfg.sensor_width_mm!r} must be 0 (unset) or the "
                    "sensor's longer side in millimetres")
  found = (exif_lib.focal_from_exif(image_path, width, height, sensor_width_mm=sensor)
           if image_path and cfg.exif else None)
  if found is not None:
    hfov = _hfov_deg(found.fx, width)
    if hfov <= MAX_HFOV_DEG:
      print(f"note: intrinsics from the EXIF of {image_path}: {found.detail} (fx = "
            f"{found.fx:.1f} px, a {hfov:.1f} degree horizontal FOV)")
      return found.fx, found.source, found.detail
    print(f"note: ignoring the EXIF of {image_path}: {found.detail} gives a {hfov:.0f} "
          f"degree horizontal FOV")
  default = float(cfg.default_hfov_deg)
  if not 0.0 < default <= MAX_HFOV_DEG:
    raise UserError(f"input.default_hfov_deg={default:g} must be in (0, {MAX_HFOV_DEG:g}] "
                    "degrees")
  fx = camera_lib.fx_from_hfov(default, width)
  where = " and none in the image's EXIF" if image_path and cfg.exif else ""
  print(f"note: no intrinsics given{where}; assuming a {default:g} degree horizontal FOV "
        f"(fx = {fx:.1f}; set input.fx or input.hfov_deg)")
  return fx, "default", f"input.default_hfov_deg {default:g}"


def _intrinsics(cfg, width: int, height: int, image_path: str = ""):
  """(fx, fy, cx, cy, source, detail) of a width x height image (see the docstring)."""
  fx, source, detail = _focal(cfg, width, height, image_path)
  fy = float(cfg.fy) or fx
  cx = float(cfg.cx) if cfg.cx >= 0 else width / 2.0
  cy = float(cfg.cy) if cfg.cy >= 0 else height / 2.0
  if fx <= 0 or fy <= 0 or not (0 <= cx <= width and 0 <= cy <= height):
    raise UserError(f"intrinsics fx={fx} fy={fy} cx={cx} cy={cy} do not fit the "
                    f"{width}x{height} image (need fx, fy > 0 and the principal point inside)")
  if _hfov_deg(fx, width) > MAX_HFOV_DEG:
    raise UserError(f"fx={fx} gives a field of view over {MAX_HFOV_DEG:g} degrees for width "
                    f"{width}")
  return fx, fy, cx, cy, source, detail


def _synthetic_input(cfg, poses):
  room = synthetic.make_room(int(cfg.synthetic_seed))
  width, height = working_size(cfg, (int(cfg.synthetic_width), int(cfg.synthetic_height)))
  cam = synthetic.default_camera(width=width, height=height,
                                 hfov_deg=cfg.synthetic_hfov_deg)
  image, depth = synthetic.render_view(room, cam)
  truth = {p: synthetic.render_view(room, p.camera(cam))[0] for p in poses}
  # The pipeline works in the input camera's frame: make it the world origin.
  world_cam = camera_lib.make_camera(fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                     width=cam.width, height=cam.height)
  return InputView(image, depth, world_cam, f"synthetic_room_{cfg.synthetic_seed}", truth,
                   "synthetic", f"the room's {float(cfg.synthetic_hfov_deg):g} degree camera")


def dataset_camera(cfg, width: int, height: int) -> camera_lib.Camera:
  """The camera of a width x height Replica-layout image at the world origin.

  Intrinsics from `cfg` (fx/fy/cx/cy or hfov_deg) when given, else Replica's scaled
  to the image; this is the camera of the input view and of the ground truth before
  any crop or resize (rotate it with `camera.rotate_yaw` for an evaluation angle).
  """
  if cfg.fx or cfg.hfov_deg:
    fx, fy, cx, cy = _intrinsics(cfg, width, height)[:4]
  else:
    fx, fy, cx, cy = replica.scaled_intrinsics(width, height)
  return camera_lib.make_camera(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)


def _dataset_input(cfg, poses) -> InputView:
  root = cfg.dataset
  scenes = replica.require_scenes(root, "input.dataset")
  scene = str(cfg.scene)
  if not scene:
    raise UserError(f"input.dataset needs --config.input.scene=ID; {root} has scenes "
                    f"{', '.join(scenes)}")
  paths = replica.paths(root, scene)
  if not os.path.isfile(paths["input"]):
    raise UserError(f"scene {scene!r} not found: no {paths['input']}; scenes here: "
                    f"{', '.join(scenes)}")
  image = readers.load_image(paths["input"])
  h, w = image.shape[:2]
  check_image_size(image.shape, f"input image {paths['input']}")
  check_aspect_change((w, h), cfg, f"input image {paths['input']}")
  depth_path = cfg.depth or (paths["depth"] if os.path.isfile(paths["depth"]) else "")
  depth = _read_depth(depth_path, cfg.depth_png_scale, (h, w))
  if (w, h) != replica.SIZE and not (cfg.fx or cfg.hfov_deg):
    print(f"note: {paths['input']} is {w}x{h}, not {replica.SIZE[0]}x{replica.SIZE[1]}; "
          "scaling the Replica intrinsics to it")
  cam = dataset_camera(cfg, w, h)
  width, height = working_size(cfg, (w, h))
  kw = dict(crop_multiple=cfg.crop_multiple, width=width, height=height)
  image_p, depth_p, cam_p = preprocess(image, depth, cam, **kw)
  truth = {}
  has_gt = os.path.isdir(os.path.join(root, "gt"))
  for pose in poses:
    if pose.yaw_deg is None or not pose.is_pure_rotation:  # the layout's views are yaws
      continue
    if pose.yaw_deg == 0.0:
      truth[pose] = image_p
    elif has_gt and pose.yaw_deg in replica.ANGLES:
      path = paths["gt"][pose.yaw_deg]
      if not os.path.isfile(path):
        raise UserError(f"ground-truth view missing: {path}")
      gt = readers.load_image(path)
      if gt.shape != image.shape:
        raise UserError(f"ground-truth view {path} is {gt.shape[1]}x{gt.shape[0]} but the "
                        f"input is {w}x{h}; they must match")
      truth[pose] = preprocess(gt, None, cam, **kw)[0]
  if not has_gt:
    print(f"note: {root} has no gt/ folder; no PSNR/SSIM against ground truth")
  source, detail = (("config", "input.fx/fy" if cfg.fx else "input.hfov_deg")
                    if cfg.fx or cfg.hfov_deg else
                    ("dataset", f"Replica's intrinsics scaled to {w}x{h}"))
  return InputView(image_p, depth_p, cam_p, os.path.basename(paths["input"]), truth, source,
                   detail)


def load_input(cfg, poses) -> InputView:
  """Builds I0 from `config.input`; ground truth (when known) at each `schedule.Pose`."""
  check_working_size(cfg)
  if cfg.dataset:
    if cfg.image:
      raise UserError("give either input.image or input.dataset, not both")
    return _dataset_input(cfg, poses)
  if not cfg.image:
    if cfg.depth:
      raise UserError("input.depth was given without input.image")
    return _synthetic_input(cfg, poses)
  image = readers.load_image(cfg.image)
  h, w = image.shape[:2]
  check_image_size(image.shape, f"input image {cfg.image}")
  check_aspect_change((w, h), cfg, f"input image {cfg.image}")
  depth = _read_depth(cfg.depth, cfg.depth_png_scale, (h, w))
  fx, fy, cx, cy, source, detail = _intrinsics(cfg, w, h, cfg.image)
  cam = camera_lib.make_camera(fx=fx, fy=fy, cx=cx, cy=cy, width=w, height=h)
  width, height = working_size(cfg, (w, h))
  image, depth, cam = preprocess(image, depth, cam, crop_multiple=cfg.crop_multiple,
                                 width=width, height=height)
  return InputView(image, depth, cam, cfg.image, {}, source, detail)
