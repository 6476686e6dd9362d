"""What a run writes to its workdir (all through a `fd_jax.data.workdir.StagedWorkdir`).

  config.json          the resolved config
  caption.txt          the caption t0 that prompted every inpainting
  input.png            I0 at the working size
  log.txt              the progress log
  steps/{i:02d}_{tag}_mask.png / _inpainted.png
                       per pose: the hole (white = to fill, the inpainting convention)
                       and the completed view; `_render.png`, the scene's render there
                       before inpainting, with `output.step_images=all`
  scene.ply            the final scene, standard 3DGS PLY (float32, valid Gaussians)
  scenes/, scene.npz   the scene after each step (`output.step_scenes`, STEP_SCENES):
                       counts (default)  no file: each frame of cameras.json names
                                         "scene": "scene.ply" and "scene_count" n, the
                                         step's Gaussians being the final scene's first n
                                         (merges append and compaction keeps the order),
                                         at their final values
                       all    scenes/00_input.npz (R0), scenes/{i:02d}_{tag}.npz (after
                              step i): each the compacted float32 pytree; and scene.npz,
                              the final pytree
                       final  scene.npz only;  none  neither (frames name no scene)
  cameras.json         width, height, K, caption and every frame (I0 and each pose):
                       tag, yaw_deg (null unless a published yaw pose), backward_m,
                       world-to-camera viewmat, its images, scene [, scene_count]
  views/{tag}.png      the final scene at every evaluation pose
  contact_sheet.png    those views side by side, labelled (ground truth below, if any),
                       each column shrunk so that the sheet is at most
                       `output.contact_sheet_width` px wide
  turntable.mp4/.gif   a yaw sweep over the schedule's range
  path.mp4/.gif        the final scene along I0 and the poses in visiting order
                       (`output.path_video`: auto = for a camera path; `path_video`)
  transforms.json      cameras.json's cameras as a Nerfstudio transforms.json (OpenGL
                       axes, camera-to-world; `fd_jax.data.trajectory`)
  metrics.json         per pose coverage before/after (+ PSNR/SSIM with ground truth),
                       the Gaussian count and timings
Tags: '+10', '-30' (`fd_jax.completion.schedule.Pose.file_tag`).

Every function computes on the calling thread (renders, compaction, the contact sheet)
and hands each file write to `submit(fn, *args)`: by default it runs at once; the
`OutputWriter` passes a `fd_jax.data.background.BackgroundWriter`'s, whose thread
writes while the run goes on.
"""

from __future__ import annotations

import functools
import json

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from fd_jax.completion import masking
from fd_jax.completion import path_video
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import ply

__all__ = ["save_scene", "scene_arrays", "write_start", "write_step", "write_final",
           "contact_sheet", "step_tag", "check_config", "STEP_SCENES", "STEP_IMAGES",
           "SCENE_FILE"]

STEP_SCENES = ("counts", "all", "final", "none")
STEP_IMAGES = ("inpainted", "all")
SCENE_FILE = "scene.ply"
_SCENE_LEAVES = ("means", "quats", "log_scales", "opacity_logits", "sh", "valid")


def _now(fn, *args, **kwargs):
  fn(*args, **kwargs)


def check_config(output_cfg) -> None:
  """UserError for a bad `output.step_scenes`, `step_images` or `contact_sheet_width`."""
  if output_cfg.step_scenes not in STEP_SCENES:
    raise UserError(f"output.step_scenes {output_cfg.step_scenes!r} is unknown; use counts "
                    "(the viewer's steps from scene.ply), all (every step's scene), final "
                    "(scene.npz) or none")
  if output_cfg.step_images not in STEP_IMAGES:
    raise UserError(f"output.step_images {output_cfg.step_images!r} is unknown; use "
                    "inpainted (mask and inpainted view per step) or all (also the render)")
  w = output_cfg.contact_sheet_width
  if isinstance(w, bool) or not isinstance(w, int) or w < 0:
    raise UserError(f"output.contact_sheet_width must be a whole number of pixels >= 0 (0 = "
                    f"full size), got {w!r}; e.g. --config.output.contact_sheet_width=1920")
  level = output_cfg.png_compress_level
  if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level <= 9:
    raise UserError(f"output.png_compress_level must be a zlib level 0..9, got {level!r}; "
                    "e.g. --config.output.png_compress_level=1")


def _png(config):
  """`writers.save_png` at the run's `output.png_compress_level`."""
  return functools.partial(writers.save_png,
                           compress_level=int(config.output.png_compress_level))


def step_tag(index: int, pose) -> str:
  return f"{index:02d}_{pose.file_tag}"


def scene_arrays(scene: gs.GaussianScene) -> dict:
  """The scene's valid Gaussians as numpy copies of the pytree's leaves (+ sh_degree).

  Compacted in numpy: no device arrays of a new size, so nothing compiles per step; the
  copies stay valid whatever later happens to the scene's buffers."""
  keep = np.asarray(scene.valid)
  return {"sh_degree": scene.sh_degree,
          **{k: np.asarray(getattr(scene, k))[keep] for k in _SCENE_LEAVES}}


def save_scene(path: str, scene: gs.GaussianScene) -> None:
  """The scene's valid Gaussians as an npz of the pytree's leaves (+ sh_degree)."""
  writers.save_npz(path, **scene_arrays(scene))


def _scene_entry(config, rel: str, scene) -> dict:
  """cameras.json's scene fields of a frame, for `output.step_scenes`."""
  mode = config.output.step_scenes
  if mode == "all":
    return {"scene": rel}
  if mode == "counts":
    return {"scene": SCENE_FILE, "scene_count": gs.num_valid(scene)}
  return {}


def _camera_entry(cam: camera_lib.Camera) -> dict:
  return {"viewmat": np.asarray(cam.viewmat, np.float64).round(9).tolist()}


def _write_text(path: str, text: str) -> None:
  with writers.atomic_write(path, "w") as f:
    f.write(text)


def write_start(stage, config, view, scene0, caption: str, *, submit=_now) -> dict:
  """config.json, caption.txt, input.png (and scenes/00_input.npz); returns the cameras
  record that `write_step` extends and `write_final` saves."""
  submit(writers.save_json, stage.file("config.json"),
         json.loads(config.to_json_best_effort()))
  submit(_write_text, stage.file("caption.txt"), caption + "\n")
  submit(_png(config), stage.file("input.png"), view.image)
  rel = "scenes/00_input.npz"
  if config.output.step_scenes == "all":
    submit(writers.save_npz, stage.file(rel), **scene_arrays(scene0))
  cam = view.camera
  return {"width": cam.width, "height": cam.height,
          "K": np.asarray(cam.K, np.float64).round(9).tolist(), "caption": caption,
          "frames": [{"index": 0, "tag": "input", "yaw_deg": 0.0, "backward_m": 0.0,
                      **_camera_entry(cam), "image": "input.png",
                      **_scene_entry(config, rel, scene0)}]}


def write_step(stage, config, cameras: dict, index: int, pose, cam, obs, completed, scene,
               *, submit=_now) -> None:
  """The step's hole mask (white = hole), completed view (and render, and scene)."""
  tag = step_tag(index, pose)
  files = {"mask": f"steps/{tag}_mask.png", "inpainted": f"steps/{tag}_inpainted.png"}
  if config.output.step_images == "all":
    files = {"render": f"steps/{tag}_render.png", **files}
    submit(_png(config), stage.file(files["render"]), obs.rgb)
  submit(_png(config), stage.file(files["mask"]), obs.hole)
  submit(_png(config), stage.file(files["inpainted"]), completed.image)
  rel = f"scenes/{tag}.npz"
  if config.output.step_scenes == "all":
    submit(writers.save_npz, stage.file(rel), **scene_arrays(scene))
  cameras["frames"].append({"index": index, "tag": pose.file_tag,
                            "yaw_deg": None if pose.yaw_deg is None else float(pose.yaw_deg),
                            "backward_m": float(pose.backward_m), **_camera_entry(cam),
                            **files, **_scene_entry(config, rel, scene)})


def _label_row(labels, width: int, height: int = 18) -> np.ndarray:
  """A black strip [height, len(labels) * width, 3] with each label centred on its column."""
  strip = Image.new("RGB", (len(labels) * width, height))
  draw = ImageDraw.Draw(strip)
  font = ImageFont.load_default()
  for i, text in enumerate(labels):
    w = draw.textlength(text, font=font)
    draw.text((i * width + (width - w) / 2, 3), text, fill=(255, 255, 255), font=font)
  return np.asarray(strip, np.float32) / 255.0


def _shrunk(image: np.ndarray, width: int) -> np.ndarray:
  """`image` float [H, W, 3] in [0, 1] resized (area-averaged) to `width` px wide, the
  aspect ratio kept; itself when it is that wide already."""
  h, w = image.shape[:2]
  if width >= w:
    return image
  size = (width, max(1, round(h * width / w)))
  out = Image.fromarray(writers.to_uint8(image)).resize(size, Image.Resampling.BOX)
  return np.asarray(out, np.float32) / 255.0


def contact_sheet(poses, renders: dict, ground_truth: dict, *, max_width: int = 0
                  ) -> np.ndarray:
  """The visited poses' renders side by side under yaw labels, the ground truth below
  (black where a pose has none); float32 [h, w, 3]. `max_width` > 0: each column is
  shrunk (area-averaged) to at most `max_width // columns` px wide."""
  order = schedule_lib.evaluation_poses(poses)  # the visited poses only, by yaw
  width = renders[order[0]].shape[1]
  if max_width > 0:
    width = min(width, max(1, int(max_width) // len(order)))
  labels = [p.key if p.yaw_deg is None else f"yaw {p.key}" for p in order]
  rows = [_label_row(labels, width),
          np.concatenate([_shrunk(renders[p], width) for p in order], 1)]
  if ground_truth:
    rows += [_label_row(["ground truth"] * len(order), width),
             np.concatenate([_shrunk(ground_truth.get(p, np.zeros_like(renders[p])), width)
                             for p in order], 1)]
  return np.concatenate(rows, 0)


def _pose_metrics(config, out, truth, seen) -> dict:
  observed = np.asarray(masking.coverage_mask(out.alpha, threshold=config.mask.alpha_threshold))
  entry = {"coverage_before": float(np.mean(seen)), "coverage_after": float(np.mean(observed))}
  if truth is not None:  # seen: the pixels the input-only scene R0 already covered
    entry["psnr"] = float(metrics.psnr(out.rgb, truth))
    entry["ssim"] = float(metrics.ssim(out.rgb, truth))
    entry["psnr_observed"] = float(metrics.psnr(out.rgb, truth, seen))
    entry["psnr_hole"] = float(metrics.psnr(out.rgb, truth, ~seen)) if (~seen).any() else None
  return entry


def _save_video(stage, name: str, frames, fmt: str, log) -> None:
  """`name`.mp4 (fmt mp4), or `name`.gif (fmt gif, or no H.264 encoder: said in `log`)."""
  if fmt == "mp4":
    try:
      writers.save_mp4(stage.file(f"{name}.mp4"), frames)
      return
    except RuntimeError as e:
      log(f"note: {e}; writing {name}.gif instead")
  writers.save_gif(stage.file(f"{name}.gif"), frames)


def _turntable(stage, config, poses, renderer, scene, cam0, log, submit=_now) -> None:
  yaws = [p.yaw_deg for p in poses if p.yaw_deg is not None] + [0.0]
  lo, hi = min(yaws), max(yaws)
  # There and back: the way back shows the same renders in reverse.
  frames = [renderer(scene, camera_lib.rotate_yaw(cam0, a)).rgb
            for a in np.linspace(lo, hi, config.output.turntable_frames)]
  frames += frames[::-1]
  submit(_save_video, stage, "turntable", frames, config.output.turntable_format, log)


def write_final(stage, config, view, poses, eval_poses, scene, renderer, initial_observed,
                cameras, log, *, submit=_now) -> dict:
  """scene.ply (and scene.npz), cameras.json (and as Nerfstudio's transforms.json),
  views/, contact sheet, turntable, path video; returns the metrics dict (per-pose
  entries under "angles", keyed by `Pose.key`)."""
  # The final scene is not changed after the run (no stage donates it), so the writer
  # thread may read it as it is.
  submit(ply.write_ply, stage.file(SCENE_FILE), scene)
  if config.output.step_scenes in ("all", "final"):
    submit(writers.save_npz, stage.file("scene.npz"), **scene_arrays(scene))
  submit(writers.save_json, stage.file("cameras.json"), cameras)
  submit(path_video.write_transforms, stage.file(path_video.TRANSFORMS_NAME), cameras)
  per_angle, renders = {}, {}
  for pose in eval_poses:
    out = renderer(scene, pose.camera(view.camera))
    renders[pose] = out.rgb
    submit(_png(config), stage.file("views", f"{pose.file_tag}.png"), out.rgb)
    per_angle[pose.key] = _pose_metrics(config, out, view.ground_truth.get(pose),
                                        initial_observed[pose])
  submit(_png(config), stage.file("contact_sheet.png"),
         contact_sheet(poses, renders, view.ground_truth,
                       max_width=int(config.output.contact_sheet_width)))
  if config.output.turntable:
    _turntable(stage, config, poses, renderer, scene, view.camera, log, submit)
  path_video.write_path_video(stage, config, poses, renderer, scene, view.camera, log)
  for a, e in per_angle.items():
    log(f"  pose {a:>6}: coverage {100 * e['coverage_before']:.1f}% -> "
        f"{100 * e['coverage_after']:.1f}%" +
        (f", PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.3f}" if "psnr" in e else ""))
  return {"angles": per_angle, "num_gaussians": gs.num_valid(scene),
          "caption_file": "caption.txt"}
