"""The viser scene of a completion run: splats, camera frustums with images, GUI.

Cameras: fd_jax's `viewmat` is world-to-camera with OpenCV axes (x right, y down,
z forward); viser's cameras and frustums use the same axes but are posed camera-to-world
(`wxyz` of R^T, `position` = the camera centre -R^T t) with a vertical field of view
`fov = 2 atan(H / (2 fy))` in radians. The world is the input camera's frame, so the
scene's up direction is -y.

Scene nodes: /scene/{key} (one splat set, only the selected one visible),
/cameras/{index:02d} (frustums, scaled to the scene; a click moves the clicking client's
view there), /path (the run's camera path in visiting order, line segments above
the frustums' images). A client's
first view is `layout.initial_view`: set back behind and above the cameras, looking at
the scene's centre (sizes and positions: `fd_jax.viewer.layout`).
GUI (live server only): the scene dropdown, the frustum image (render, mask,
inpainted), a cameras checkbox, a yaw slider over the schedule's range, the caption.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib
from fd_jax.viewer import layout
from fd_jax.viewer import run as run_lib
from fd_jax.viewer import splats

__all__ = ["import_viser", "SceneChoice", "scene_choices", "SceneSplats", "camera_pose",
           "RunViewer", "FINAL"]

FINAL = "final"
_FRUSTUM_COLOUR = {0: (230, 159, 0)}  # I0 in orange, the schedule in blue
_STEP_COLOUR = (0, 114, 178)
_THICKNESS = 0.03  # frustum and path lines, a fraction of the frustum scale (world units)


def import_viser():
  """The viser module, or a UserError naming the extra to install."""
  try:
    import viser  # pylint: disable=g-import-not-at-top
  except ImportError:
    raise UserError("the viewer needs the [viewer] extra (viser): pip install -e '.[viewer]'"
                    ) from None
  return viser


@dataclasses.dataclass(frozen=True)
class SceneChoice:
  key: str  # node name under /scene/
  label: str  # the dropdown entry
  path: str  # .npz or .ply file
  count: int | None = None  # its first `count` Gaussians only (None: all)


def scene_choices(run: run_lib.Run) -> list[SceneChoice]:
  """The final scene, then R0 and the scene after each merge step (those the run kept:
  a file, or a count of the final scene's Gaussians)."""
  out = [SceneChoice(FINAL, "final scene", run.final_scene)]
  for f in run.frames:
    if f.scene is None:
      continue
    label = "R0 (input only)" if f.index == 0 else f"after step {f.index} (yaw {f.tag})"
    out.append(SceneChoice(f"{f.index:02d}_{f.tag}", label, f.scene, f.scene_count))
  return out


class SceneSplats:
  """`scenes(key)`: the viser splats (`splats.to_viser`) of the `scene_choices(run)` entry
  `key`, converted on first use and cached (switching back is instant). A choice with a
  count is a prefix of its file's splats: the file is converted once (the final scene's
  own, when it is that file), then sliced."""

  def __init__(self, run: run_lib.Run):
    self.run = run
    self.choices = scene_choices(run)
    self._splats = {}  # key -> converted arrays
    self._files = {}  # path -> converted arrays of a file that steps take prefixes of

  def __call__(self, key: str):
    if key not in self._splats:
      choice = next(c for c in self.choices if c.key == key)
      if choice.count is None:
        self._splats[key] = splats.to_viser(splats.load_scene(choice.path))
      else:
        whole = self._file(choice.path)
        if choice.count > len(whole[0]):
          raise UserError(f"{choice.path} holds {len(whole[0])} Gaussians, fewer than the "
                          f"{choice.count} of {choice.label}; the run's files do not match")
        self._splats[key] = tuple(a[:choice.count] for a in whole)
    return self._splats[key]

  def _file(self, path: str):
    if path == self.run.final_scene:
      return self(FINAL)
    if path not in self._files:
      self._files[path] = splats.to_viser(splats.load_scene(path))
    return self._files[path]


def camera_pose(camera: camera_lib.Camera):
  """(wxyz [4], position [3], vertical fov in radians) of an fd_jax camera for viser."""
  import viser.transforms as vtf  # pylint: disable=g-import-not-at-top
  viewmat = np.asarray(camera.viewmat, np.float64)
  r_wc = viewmat[:3, :3].T
  position = -r_wc @ viewmat[:3, 3]
  wxyz = vtf.SO3.from_matrix(r_wc).wxyz
  fov = 2.0 * np.arctan(0.5 * camera.height / float(camera.fy))
  return np.asarray(wxyz), position, float(fov)


def _c2w(camera: camera_lib.Camera) -> np.ndarray:
  """float64 [4, 4] camera-to-world of an fd_jax camera (the rigid inverse)."""
  v = np.asarray(camera.viewmat, np.float64)
  out = np.eye(4)
  out[:3, :3], out[:3, 3] = v[:3, :3].T, -v[:3, :3].T @ v[:3, 3]
  return out


def _frame_image(frame: run_lib.Frame, kind: str):
  from fd_jax.data import readers  # pylint: disable=g-import-not-at-top
  path = frame.images.get("image" if frame.index == 0 else kind)
  if path is None:
    return None
  image = np.asarray(readers.load_image(path), np.float32)
  if image.ndim == 2:
    image = np.repeat(image[..., None], 3, -1)
  return (np.clip(image[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class RunViewer:
  """Builds the scene of `run` on a `viser.ViserServer` and keeps it in step with the GUI.

  `gui=False` (the static export) adds the scene nodes only; `background` is the
  run's render background colour (RGB in [0, 1]).
  """

  def __init__(self, server, run: run_lib.Run, *, background=(0.0, 0.0, 0.0),
               gui: bool = True):
    self.server, self.run = server, run
    self._scenes = SceneSplats(run)
    self.choices = self._scenes.choices
    self._nodes = {}  # key -> splat handle
    self._frustums = {}
    self._lock = threading.Lock()
    self.image_kind = "inpainted"
    self.current = None
    self.cameras = [run.camera(f) for f in run.frames]
    server.scene.set_up_direction("-y")
    bg = (np.clip(np.asarray(background, np.float32), 0, 1) * 255 + 0.5).astype(np.uint8)
    server.scene.set_background_image(np.broadcast_to(bg, (8, 8, 3)).copy(), format="png")
    self.c2ws = [_c2w(c) for c in self.cameras]  # the path, in visiting order
    centers = self.splats(FINAL)[0]
    self._frustum_scale = layout.frustum_scale(layout.scene_depth(centers, self.c2ws[0]))
    # Set back from the cameras, so the first view shows the scene and the frustums,
    # not the inside of I0's frustum.
    self.initial_view = layout.initial_view(self.c2ws, centers,
                                            fov=camera_pose(self.cameras[0])[2])
    server.initial_camera.position = tuple(self.initial_view.position)  # also "reset view"
    server.initial_camera.look_at = tuple(self.initial_view.look_at)
    server.initial_camera.up = tuple(self.initial_view.up)
    server.initial_camera.fov = self.initial_view.fov
    self.show_scene(FINAL)
    self.add_frustums()
    self.path = self.add_path()
    self.gui = None
    if gui:
      self._add_gui()

  # -- scene --------------------------------------------------------------------------

  def splats(self, key: str):
    """(centers, covariances, rgbs, opacities) of scene `key` (`SceneSplats`)."""
    return self._scenes(key)

  def add_scene_node(self, key: str, *, visible: bool):
    centers, covs, rgbs, opacities = self.splats(key)
    node = self.server.scene.add_gaussian_splats(f"/scene/{key}", centers=centers,
                                                 covariances=covs, rgbs=rgbs,
                                                 opacities=opacities, visible=visible)
    self._nodes[key] = node
    return node

  def show_scene(self, key: str) -> None:
    """Makes `key` the one visible scene (added on first use, kept hidden after)."""
    if key not in {c.key for c in self.choices}:
      raise ValueError(f"unknown scene {key!r}; choose one of "
                       f"{', '.join(c.key for c in self.choices)}")
    with self._lock:
      if key not in self._nodes:
        self.add_scene_node(key, visible=True)
      for k, node in self._nodes.items():
        node.visible = k == key
      self.current = key

  # -- cameras ------------------------------------------------------------------------

  def add_frustums(self) -> None:
    for frame, cam in zip(self.run.frames, self.cameras):
      wxyz, position, fov = camera_pose(cam)
      handle = self.server.scene.add_camera_frustum(
          f"/cameras/{frame.index:02d}", fov=fov, aspect=cam.width / cam.height,
          scale=self._frustum_scale, thickness=_THICKNESS * self._frustum_scale,
          color=_FRUSTUM_COLOUR.get(frame.index, _STEP_COLOUR),
          image=_frame_image(frame, self.image_kind), format="png", wxyz=wxyz,
          position=position)
      handle.on_click(lambda event, c=cam: self.move_client(event.client, c))
      self._frustums[frame.index] = (handle, frame)

  def add_path(self):
    """The path's polyline (/path; None for a run of one camera): above the frustums'
    images in visiting order, orange at I0 fading to blue at the last pose
    (`layout.path_segments`)."""
    segments = layout.path_segments(self.c2ws, self._frustum_scale, fov=self.initial_view.fov)
    if not len(segments):
      return None
    t = np.linspace(0.0, 1.0, len(segments) + 1)[:, None]
    start, end = (np.asarray(c, np.float64) for c in (_FRUSTUM_COLOUR[0], _STEP_COLOUR))
    rgb = ((1 - t) * start + t * end).round().astype(np.uint8)
    colours = np.stack([rgb[:-1], rgb[1:]], axis=1)
    return self.server.scene.add_line_segments("/path", points=segments.astype(np.float32),
                                               colors=colours,
                                               thickness=_THICKNESS * self._frustum_scale)

  def set_image_kind(self, kind: str) -> None:
    """Shows each step frustum's `kind` image (render, mask or inpainted)."""
    self.image_kind = kind
    for handle, frame in self._frustums.values():
      if frame.index:
        handle.image = _frame_image(frame, kind)

  def set_cameras_visible(self, visible: bool) -> None:
    """Shows or hides the frustums and the path."""
    for handle, _ in self._frustums.values():
      handle.visible = bool(visible)
    if self.path is not None:
      self.path.visible = bool(visible)

  @staticmethod
  def move_client(client, camera: camera_lib.Camera) -> None:
    """Puts `client`'s view at `camera` (pose and vertical field of view)."""
    wxyz, position, fov = camera_pose(camera)
    r_wc = np.asarray(camera.viewmat, np.float64)[:3, :3].T
    with client.atomic():
      client.camera.fov = fov
      client.camera.up_direction = -r_wc[:, 1]
      client.camera.position = position
      client.camera.look_at = position + r_wc[:, 2]
      client.camera.wxyz = wxyz

  def move_client_to_initial_view(self, client) -> None:
    """Puts `client`'s view at `initial_view` (set back, looking at the scene)."""
    v = self.initial_view
    with client.atomic():
      client.camera.fov = v.fov
      client.camera.up_direction = v.up
      client.camera.position = v.position
      client.camera.look_at = v.look_at

  def yaw_camera(self, yaw_deg: float) -> camera_lib.Camera:
    """The input camera turned by `yaw_deg` (positive toward +x, the pipeline's yaw)."""
    return camera_lib.rotate_yaw(self.cameras[0], float(yaw_deg))

  def move_all(self, camera: camera_lib.Camera) -> None:
    for client in self.server.get_clients().values():
      self.move_client(client, camera)

  # -- GUI ----------------------------------------------------------------------------

  def _add_gui(self) -> None:
    gui = self.server.gui
    labels = {c.label: c.key for c in self.choices}
    scene = gui.add_dropdown("scene", tuple(labels), initial_value=self.choices[0].label)
    kinds = tuple(k for k in ("inpainted", "render", "mask")  # those the run kept
                  if any(k in f.images for f in self.run.frames[1:])) or ("inpainted",)
    images = gui.add_dropdown("camera images", kinds,
                              initial_value=self.image_kind,
                              hint="what the frustum of each schedule pose shows")
    show = gui.add_checkbox("show cameras", True)
    lo, hi = self.run.yaw_range
    yaw = gui.add_slider("yaw (deg)", min=float(lo), max=float(hi), step=1.0,
                         initial_value=0.0, hint="turns the view about the input camera")
    views = gui.add_dropdown("go to camera", tuple(f.label for f in self.run.frames),
                             initial_value=self.run.frames[0].label)
    caption = self.run.caption or "(no caption)"
    gui.add_markdown(f"**Caption:** {caption}")
    scene.on_update(lambda _: self.show_scene(labels[scene.value]))
    images.on_update(lambda _: self.set_image_kind(images.value))
    show.on_update(lambda _: self.set_cameras_visible(show.value))
    yaw.on_update(lambda _: self.move_all(self.yaw_camera(yaw.value)))
    by_label = {f.label: c for f, c in zip(self.run.frames, self.cameras)}
    views.on_update(lambda _: self.move_all(by_label[views.value]))
    self.server.on_client_connect(self.move_client_to_initial_view)
    self.gui = {"scene": scene, "images": images, "show_cameras": show, "yaw": yaw,
                "views": views}
