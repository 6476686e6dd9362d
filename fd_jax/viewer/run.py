"""A completion run's workdir, read for the viewer (see fd_jax/completion/pipeline.py).

  config.json   the run's config (render.background is the viewer's background)
  cameras.json  {"width": W, "height": H, "K": [[3x3]] (px), "caption": str,
                 "frames": [{"index": i, "tag": "+10", "yaw_deg" (null: not a yaw pose),
                             "backward_m",
                             "viewmat": [[4x4]] world-to-camera (OpenCV axes),
                             "image" (frame 0: input.png) or "render", "mask",
                             "inpainted" (steps/{i:02d}_{tag}_*.png; mask white = hole),
                             "scene": the scene after merge step i (R0 for frame 0):
                                      "scenes/{i:02d}_{tag}.npz" (output.step_scenes=all),
                                      or "scene.ply" with "scene_count": n, its first n
                                      Gaussians (counts); absent: not kept}]}
  scene.npz     the final scene (output.step_scenes all / final), else scene.ply
Paths in cameras.json are relative to the workdir. A folder without cameras.json is
not a run (UserError).
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

__all__ = ["Frame", "Run", "load_run", "IMAGE_KINDS"]

IMAGE_KINDS = ("image", "render", "mask", "inpainted")


@dataclasses.dataclass(frozen=True)
class Frame:
  """One camera of the run: I0 (index 0) or the pose of merge step `index`."""

  index: int
  tag: str
  yaw_deg: float | None  # None: a pose that is not a published yaw (schedule.Pose)
  backward_m: float
  viewmat: np.ndarray  # [4, 4] world-to-camera
  images: dict  # kind (IMAGE_KINDS) -> absolute path of an existing PNG
  scene: str | None  # absolute path of the scene after this step (R0 for frame 0)
  scene_count: int | None = None  # only the first n Gaussians of `scene` (None: all)

  @property
  def label(self) -> str:
    if self.index == 0:
      return "input (I0)"
    return f"step {self.index}: {'pose' if self.yaw_deg is None else 'yaw'} {self.tag}"


@dataclasses.dataclass(frozen=True)
class Run:
  workdir: str
  width: int
  height: int
  K: np.ndarray  # [3, 3] pixels  pylint: disable=invalid-name
  caption: str
  frames: list  # [Frame], frame 0 = the input view
  final_scene: str  # absolute path of scene.npz, or of scene.ply without one
  background: tuple  # RGB in [0, 1]: config.json's render.background (black if absent)

  def camera(self, frame: Frame) -> camera_lib.Camera:
    """The fd_jax camera of a frame (the working size and intrinsics)."""
    k = self.K
    return camera_lib.make_camera(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2],
                                  width=self.width, height=self.height,
                                  viewmat=frame.viewmat)

  @property
  def yaw_range(self) -> tuple[float, float]:
    """(min, max) yaw in degrees over every frame (0 included: the input)."""
    yaws = [f.yaw_deg for f in self.frames if f.yaw_deg is not None] + [0.0]
    return min(yaws), max(yaws)


def _matrix(value, shape, where):
  try:
    m = np.asarray(value, np.float64)
  except (TypeError, ValueError):
    m = None
  if m is None or m.shape != shape or not np.all(np.isfinite(m)):
    raise UserError(f"{where} must be a finite {shape[0]}x{shape[1]} matrix")
  return m


def load_run(workdir: str) -> Run:
  """The run in `workdir`; UserError when it is not a run or a listed file is missing."""
  path = os.path.join(workdir, "cameras.json")
  if not os.path.isdir(workdir):
    raise UserError(f"workdir {workdir} is not a folder")
  if not os.path.isfile(path):
    raise UserError(f"{workdir} is not a run of experiments/complete_scene.py (no "
                    "cameras.json); run it first, or pass the run's --workdir")
  try:
    with open(path, encoding="utf-8") as f:
      data = json.load(f)
    width, height = int(data["width"]), int(data["height"])
    k = _matrix(data["K"], (3, 3), f"{path}: K")
    raw_frames = list(data["frames"])
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise UserError(f"{path} is not a valid cameras.json ({type(e).__name__}: {e})") from None

  def existing(rel, what):
    p = os.path.join(workdir, rel)
    if not os.path.isfile(p):
      raise UserError(f"{what} {rel} is missing from the run {workdir}")
    return p

  frames = []
  for j, fr in enumerate(raw_frames):
    where = f"{path}: frames[{j}]"
    try:
      images = {kind: existing(fr[kind], f"{where}.{kind}") for kind in IMAGE_KINDS
                if fr.get(kind)}
      scene = existing(fr["scene"], f"{where}.scene") if fr.get("scene") else None
      count = fr.get("scene_count")
      if count is not None and (isinstance(count, bool) or not isinstance(count, int)
                                or count < 0):
        raise UserError(f"{where}.scene_count must be a count of Gaussians, got {count!r}")
      yaw = None if fr["yaw_deg"] is None else float(fr["yaw_deg"])
      frames.append(Frame(int(fr["index"]), str(fr["tag"]), yaw,
                          float(fr.get("backward_m", 0.0)),
                          _matrix(fr["viewmat"], (4, 4), f"{where}.viewmat"), images, scene,
                          count))
    except UserError:
      raise
    except (KeyError, TypeError, ValueError) as e:
      raise UserError(f"{where} is malformed ({type(e).__name__}: {e})") from None
  if not frames or frames[0].index != 0:
    raise UserError(f"{path}: frames must start with the input view (index 0)")
  caption = str(data.get("caption", ""))
  if not caption and os.path.isfile(os.path.join(workdir, "caption.txt")):
    with open(os.path.join(workdir, "caption.txt"), encoding="utf-8") as f:
      caption = f.read().strip()
  final = (os.path.join(workdir, "scene.npz") if os.path.isfile(os.path.join(workdir, "scene.npz"))
           else existing("scene.ply", "the final scene"))
  return Run(workdir, width, height, k, caption, frames, final, _background(workdir))


def _background(workdir) -> tuple:
  path = os.path.join(workdir, "config.json")
  try:
    with open(path, encoding="utf-8") as f:
      bg = json.load(f)["render"]["background"]
    bg = tuple(float(x) for x in bg)
    if len(bg) == 3:
      return bg
  except (OSError, ValueError, KeyError, TypeError):
    pass
  return (0.0, 0.0, 0.0)  # the renderer's own default (no background = black)
