r"""Real-data check: splat the left Middlebury 'motorcycle' view at the right camera.

  python experiments/motorcycle_stereo.py            # prints PSNR / SSIM, writes nothing
  python experiments/motorcycle_stereo.py --workdir runs/motorcycle --scale=0.5

scikit-image ships the rectified pair with the left disparity (no download). The left
view becomes per-pixel Gaussians at its true depth Z = f B / (d + doffs) (geometric
predictor, the pipeline's defaults), rendered at the right camera (centre B to the
right, principal point shifted by doffs), and compared with the REAL right image on the
pixels the splats cover. The baseline is the un-warped left image on the same pixels.
Calibration (741x500): f = 994.978 px, cx0 = 311.193, cy = 254.877, doffs = 31.086,
B = 193.001 mm; Middlebury quotes pixel centres at integers, fd_jax at +0.5.
"""

from __future__ import annotations

import cv2
import numpy as np
from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

# pylint: disable=g-import-not-at-top,wrong-import-position
from fd_jax.completion import pipeline
from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import rasterizer
# pylint: enable=g-import-not-at-top,wrong-import-position

F_PX, CX0, CY, DOFFS, BASELINE_M = 994.978, 311.193, 254.877, 31.086, 0.193001
MIN_SCALE, MAX_SCALE = 0.1, 2.0  # 74x50 to 1482x1000 px

_CONFIG = cli.define_config("configs/default.py")
_SCALE = flags.DEFINE_float("scale", 0.5, f"Resize factor of the 741x500 pair "
                            f"({MIN_SCALE} to {MAX_SCALE}).")
_WORKDIR = cli.define_workdir(required=False,
                              help_string="Optional folder for renders and metrics.")
_OVERWRITE = cli.define_overwrite()


def load_pair(scale: float):
  """(left, right [h,w,3] float32, depth [h,w] metres or inf, left cam, right cam)."""
  from skimage import data  # pylint: disable=g-import-not-at-top
  left, right, disp = data.stereo_motorcycle()
  depth = np.where(np.isfinite(disp), F_PX * BASELINE_M / (disp + DOFFS), np.inf)
  h, w = int(round(left.shape[0] * scale)), int(round(left.shape[1] * scale))
  sx, sy = w / left.shape[1], h / left.shape[0]
  def resize(img):
    return cv2.resize(img.astype(np.float32) / 255.0, (w, h), interpolation=cv2.INTER_AREA)
  depth = cv2.resize(depth.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
  left_cam = camera_lib.make_camera(fx=F_PX * sx, fy=F_PX * sy, cx=(CX0 + 0.5) * sx,
                                    cy=(CY + 0.5) * sy, width=w, height=h)
  right_cam = camera_lib.make_camera(fx=F_PX * sx, fy=F_PX * sy, cx=(CX0 + DOFFS + 0.5) * sx,
                                     cy=(CY + 0.5) * sy, width=w, height=h)
  right_cam = camera_lib.translate(right_cam, np.array([BASELINE_M, 0.0, 0.0], np.float32))
  return resize(left), resize(right), depth, left_cam, right_cam


def evaluate(config, scale: float = 0.5):
  """(metrics, images): the splatted left view vs the real right view, covered pixels.

  `config` is `configs/default.py`'s (predictor and render sections are used).
  """
  left, right, depth, left_cam, right_cam = load_pair(scale)
  predict = pipeline.make_predictor(config)
  scene = predict(left, np.where(np.isfinite(depth), depth, 0.0), left_cam)
  out = rasterizer.render(scene, right_cam, eps2d=float(config.render.eps2d),
                          tile_size=int(config.render.tile_size))
  covered = np.asarray(out.alpha) > float(config.mask.alpha_threshold)
  rgb = np.asarray(out.rgb)
  result = {
      "size": [left.shape[1], left.shape[0]],
      "covered_fraction": float(covered.mean()),
      "psnr": float(metrics.psnr(rgb, right, covered)),
      "ssim": float(metrics.ssim(rgb, right, covered)),
      "psnr_unwarped": float(metrics.psnr(left, right, covered)),
      "ssim_unwarped": float(metrics.ssim(left, right, covered)),
  }
  return result, {"render": rgb, "covered": covered, "left": left, "right": right}


def main(argv):
  cli.no_extra_args(argv)
  if not MIN_SCALE <= _SCALE.value <= MAX_SCALE:
    raise UserError(f"--scale={_SCALE.value} must be between {MIN_SCALE} and {MAX_SCALE}")
  if _WORKDIR.value:
    cli.prepare_workdir(_WORKDIR.value, _OVERWRITE.value)
  result, images = evaluate(_CONFIG.value, _SCALE.value)
  print(writers.dumps_json(result, indent=2))
  if _WORKDIR.value:
    with workdir_lib.StagedWorkdir(_WORKDIR.value) as stage:
      writers.save_json(stage.file("metrics.json"), result)
      for name in ("render", "left", "right", "covered"):
        writers.save_png(stage.file(f"{name}.png"), images[name])


if __name__ == "__main__":
  cli.run(main)
