r"""Real-data check: splat the left Middlebury 'motorcycle' view at the right camera.

  python experiments/motorcycle_stereo.py            # prints PSNR / SSIM, writes nothing
  python experiments/motorcycle_stereo.py --workdir runs/motorcycle --scale=0.5
  python experiments/motorcycle_stereo.py --complete   # + the pipeline and warp_depth_2d

scikit-image ships the rectified pair with the left disparity (no download). The left
view becomes per-pixel Gaussians at its true depth Z = f B / (d + doffs) (geometric
predictor, the pipeline's defaults), rendered at the right camera (centre B to the
right, principal point shifted by doffs), and compared with the REAL right image on the
pixels the splats cover. The baseline is the un-warped left image on the same pixels.
With --complete, the full pipeline also runs from the left view (its true depth, invalid
disparities filled by `depth_warp.fill_hole_depth`) visiting the right camera's pose, and
its completed scene is rendered at the right camera; beside it the `warp_depth_2d`
baseline (the left view forward-warped through the same depth, its hole inpainted by the
same inpainter and prompt). Both are scored on the covered pixels and on the full frame.
Calibration (741x500): f = 994.978 px, cx0 = 311.193, cy = 254.877, doffs = 31.086,
B = 193.001 mm; Middlebury quotes pixel centres at integers, fd_jax at +0.5.
"""

from __future__ import annotations

import os
import tempfile

import cv2
import numpy as np
from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

# pylint: disable=g-import-not-at-top,wrong-import-position
from configs import eval_replica20
from fd_jax import backends
from fd_jax.completion import masking, pipeline, schedule
from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError
from fd_jax.evaluation import depth_warp, metrics
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import rasterizer
# pylint: enable=g-import-not-at-top,wrong-import-position

F_PX, CX0, CY, DOFFS, BASELINE_M = 994.978, 311.193, 254.877, 31.086, 0.193001
MIN_SCALE, MAX_SCALE = 0.1, 2.0  # 74x50 to 1482x1000 px
# The predictor of the 25.3 dB figure (issue #25's target, commit 7749cc1): one Gaussian a
# pixel at footprint 0.5. Today's R0 (two layers, the second one the background at depth
# edges) covers more pixels, disocclusion edges the old splat left out; the completed
# scene is also scored on the old splat's covered pixels, where the figure was measured.
REFERENCE_PREDICTOR = {"scale_factor": 0.5, "second_layer": False}

_CONFIG = cli.define_config("configs/default.py")
_SCALE = flags.DEFINE_float("scale", 0.5, f"Resize factor of the 741x500 pair "
                            f"({MIN_SCALE} to {MAX_SCALE}).")
_WORKDIR = cli.define_workdir(required=False,
                              help_string="Optional folder for renders and metrics.")
_OVERWRITE = cli.define_overwrite()
_COMPLETE = flags.DEFINE_bool("complete", False, "Also run the full pipeline to the right "
                              "camera and the warp_depth_2d baseline (full-frame PSNR).")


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


def reference_mask(config, scale: float = 0.5) -> np.ndarray:
  """[h, w] bool: the pixels the 25.3 dB figure was measured on, `evaluate`'s covered
  pixels with `config`'s predictor set to REFERENCE_PREDICTOR (88 % at 0.5x)."""
  cfg = config.copy_and_resolve_references()
  with cfg.unlocked():
    cfg.predictor.update(REFERENCE_PREDICTOR)
  _, images = evaluate(cfg, scale)
  return images["covered"]


def evaluate_completed(config, scale: float = 0.5):
  """(metrics, images): the pipeline's completed scene and `warp_depth_2d` at the right
  camera against the real right image, on the covered pixels (R0's, as `evaluate`; and
  `reference_mask`'s: keys `*_psnr_reference`), on the pixels the depth warp lands on and
  the full frame. `config`: `configs/default.py`'s; input, turntable and path video are
  set here."""
  left, right, depth, left_cam, right_cam = load_pair(scale)
  finite = np.isfinite(depth)
  filled = depth_warp.fill_hole_depth(np.where(finite, depth, 0.0), ~finite)
  pose = schedule.Pose(translation=(BASELINE_M, 0.0, 0.0))  # the right camera's centre
  cfg = config.copy_and_resolve_references()
  with tempfile.TemporaryDirectory() as tmp, cfg.unlocked():
    cfg.input.image, cfg.input.depth = os.path.join(tmp, "left.png"), os.path.join(tmp, "d.npy")
    # 16-bit PNG: the resized left view without 8-bit rounding.
    cv2.imwrite(cfg.input.image, np.round(left[..., ::-1] * 65535).astype(np.uint16))
    np.save(cfg.input.depth, filled)
    cfg.input.fx, cfg.input.fy = float(left_cam.fx), float(left_cam.fy)
    cfg.input.cx, cfg.input.cy = float(left_cam.cx), float(left_cam.cy)
    cfg.input.width = cfg.input.height = 0
    cfg.output.turntable, cfg.output.path_video = False, "off"
    done = pipeline.complete(cfg, os.path.join(tmp, "run"), poses=[pose])
  render = lambda scene: rasterizer.render(scene, right_cam, eps2d=float(cfg.render.eps2d),
                                           tile_size=int(cfg.render.tile_size))
  r0 = render(done.initial_scene)
  covered = np.asarray(r0.alpha) > float(cfg.mask.alpha_threshold)
  completed = np.clip(np.asarray(render(done.scene).rgb), 0.0, 1.0)
  warp = depth_warp.warp_depth_2d(left, filled, left_cam, right_cam,
                                  rel_tol=eval_replica20.WARP_DEPTH_REL_TOL)
  hole = np.asarray(masking.dilate(warp.hole, pixels=int(cfg.mask.dilate_px)))
  seen = ~hole
  reference = reference_mask(config, scale)
  inpainter = backends.make_backend(backends.INPAINTERS, "inpaint", cfg.inpaint.backend, cfg)
  warped = np.where(hole[..., None], inpainter(warp.image, hole, prompt=done.caption, seed=0),
                    warp.image)
  warped = np.clip(np.asarray(warped, np.float32), 0.0, 1.0)
  result = {
      "size": [left.shape[1], left.shape[0]],
      "r0_covered_fraction": float(covered.mean()),  # R0 on the filled depth
      "r0_psnr_covered": float(metrics.psnr(np.asarray(r0.rgb), right, covered)),
      "pipeline_psnr_covered": float(metrics.psnr(completed, right, covered)),
      "pipeline_psnr": float(metrics.psnr(completed, right)),
      "pipeline_ssim": float(metrics.ssim(completed, right)),
      "warp_depth_2d_psnr_covered": float(metrics.psnr(warped, right, covered)),
      "warp_depth_2d_psnr": float(metrics.psnr(warped, right)),
      "warp_depth_2d_ssim": float(metrics.ssim(warped, right)),
      "warp_depth_2d_hole_fraction": float(hole.mean()),
      # The pixels the left view's depth warp lands on (a mask no renderer setting moves).
      "seen_fraction": float(seen.mean()),
      "r0_psnr_seen": float(metrics.psnr(np.asarray(r0.rgb), right, seen)),
      "pipeline_psnr_seen": float(metrics.psnr(completed, right, seen)),
      "warp_depth_2d_psnr_seen": float(metrics.psnr(warped, right, seen)),
      "reference_fraction": float(reference.mean()),
      "r0_psnr_reference": float(metrics.psnr(np.asarray(r0.rgb), right, reference)),
      "pipeline_psnr_reference": float(metrics.psnr(completed, right, reference)),
      "warp_depth_2d_psnr_reference": float(metrics.psnr(warped, right, reference)),
  }
  return result, {"completed": completed, "warp_depth_2d": warped}


def main(argv):
  cli.no_extra_args(argv)
  if not MIN_SCALE <= _SCALE.value <= MAX_SCALE:
    raise UserError(f"--scale={_SCALE.value} must be between {MIN_SCALE} and {MAX_SCALE}")
  if _WORKDIR.value:
    cli.prepare_workdir(_WORKDIR.value, _OVERWRITE.value)
  result, images = evaluate(_CONFIG.value, _SCALE.value)
  if _COMPLETE.value:
    more, more_images = evaluate_completed(_CONFIG.value, _SCALE.value)
    result, images = {**result, **more}, {**images, **more_images}
  print(writers.dumps_json(result, indent=2))
  if _WORKDIR.value:
    with workdir_lib.StagedWorkdir(_WORKDIR.value) as stage:
      writers.save_json(stage.file("metrics.json"), result)
      for name in images:
        writers.save_png(stage.file(f"{name}.png"), images[name])


if __name__ == "__main__":
  cli.run(main)
