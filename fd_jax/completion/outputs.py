"""What a run writes to its workdir (all through a `fd_jax.data.workdir.StagedWorkdir`).

  config.json          the resolved config
  caption.txt          the caption t0 that prompted every inpainting
  input.png            I0 at the working size
  log.txt              the progress log
  steps/{i:02d}_{tag}_render.png / _mask.png / _inpainted.png
                       per pose: the scene's render, the hole (white = to fill, the
                       inpainting convention) and the completed view
  scenes/00_input.npz  R0;  scenes/{i:02d}_{tag}.npz  the scene after step i (compacted)
  scene.ply            the final scene, standard 3DGS PLY;  scene.npz  the same pytree
  cameras.json         width, height, K, caption and every frame (I0 and each pose):
                       tag, yaw_deg (null unless a published yaw pose), backward_m,
                       world-to-camera viewmat, its images, scene
  views/{tag}.png      the final scene at every evaluation pose
  contact_sheet.png    those views side by side, labelled (ground truth below, if any)
  turntable.mp4/.gif   a yaw sweep over the schedule's range
  path.mp4/.gif        the final scene along I0 and the poses in visiting order
                       (`output.path_video`: auto = for a camera path; `path_video`)
  transforms.json      cameras.json's cameras as a Nerfstudio transforms.json (OpenGL
                       axes, camera-to-world; `fd_jax.data.trajectory`)
  metrics.json         per pose coverage before/after (+ PSNR/SSIM with ground truth),
                       the Gaussian count and timings
Tags: '+10', '-30' (`fd_jax.completion.schedule.Pose.file_tag`).
"""

from __future__ import annotations

import json

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from fd_jax.completion import masking
from fd_jax.completion import path_video
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import writers
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import ply

__all__ = ["save_scene", "write_start", "write_step", "write_final", "contact_sheet",
           "step_tag"]


def step_tag(index: int, pose) -> str:
  return f"{index:02d}_{pose.file_tag}"


def save_scene(path: str, scene: gs.GaussianScene) -> None:
  """The scene's valid Gaussians as an npz of the pytree's leaves (+ sh_degree).

  Compacted in numpy: no device arrays of a new size, so nothing compiles per step."""
  keep = np.asarray(scene.valid)
  writers.save_npz(path, sh_degree=scene.sh_degree,
                  **{k: np.asarray(getattr(scene, k))[keep]
                     for k in ("means", "quats", "log_scales", "opacity_logits", "sh", "valid")})


def _camera_entry(cam: camera_lib.Camera) -> dict:
  return {"viewmat": np.asarray(cam.viewmat, np.float64).round(9).tolist()}


def write_start(stage, config, view, scene0, caption: str) -> dict:
  """config.json, caption.txt, input.png, scenes/00_input.npz; returns the cameras record
  that `write_step` extends and `write_final` saves."""
  writers.save_json(stage.file("config.json"), json.loads(config.to_json_best_effort()))
  with writers.atomic_write(stage.file("caption.txt"), "w") as f:
    f.write(caption + "\n")
  writers.save_png(stage.file("input.png"), view.image)
  save_scene(stage.file("scenes", "00_input.npz"), scene0)
  cam = view.camera
  return {"width": cam.width, "height": cam.height,
          "K": np.asarray(cam.K, np.float64).round(9).tolist(), "caption": caption,
          "frames": [{"index": 0, "tag": "input", "yaw_deg": 0.0, "backward_m": 0.0,
                      **_camera_entry(cam), "image": "input.png",
                      "scene": "scenes/00_input.npz"}]}


def write_step(stage, cameras: dict, index: int, pose, cam, obs, completed, scene) -> None:
  """The step's render, hole mask (white = hole), completed view and scene."""
  tag = step_tag(index, pose)
  files = {"render": f"steps/{tag}_render.png", "mask": f"steps/{tag}_mask.png",
           "inpainted": f"steps/{tag}_inpainted.png", "scene": f"scenes/{tag}.npz"}
  writers.save_png(stage.file(files["render"]), obs.rgb)
  writers.save_png(stage.file(files["mask"]), obs.hole)
  writers.save_png(stage.file(files["inpainted"]), completed.image)
  save_scene(stage.file(files["scene"]), scene)
  cameras["frames"].append({"index": index, "tag": pose.file_tag,
                            "yaw_deg": None if pose.yaw_deg is None else float(pose.yaw_deg),
                            "backward_m": float(pose.backward_m), **_camera_entry(cam),
                            **files})


def _label_row(labels, width: int, height: int = 18) -> np.ndarray:
  """A black strip [height, len(labels) * width, 3] with each label centred on its column."""
  strip = Image.new("RGB", (len(labels) * width, height))
  draw = ImageDraw.Draw(strip)
  font = ImageFont.load_default()
  for i, text in enumerate(labels):
    w = draw.textlength(text, font=font)
    draw.text((i * width + (width - w) / 2, 3), text, fill=(255, 255, 255), font=font)
  return np.asarray(strip, np.float32) / 255.0


def contact_sheet(poses, renders: dict, ground_truth: dict) -> np.ndarray:
  """The visited poses' renders side by side under yaw labels, the ground truth below
  (black where a pose has none); float32 [h, w, 3]."""
  order = schedule_lib.evaluation_poses(poses)  # the visited poses only, by yaw
  width = renders[order[0]].shape[1]
  labels = [p.key if p.yaw_deg is None else f"yaw {p.key}" for p in order]
  rows = [_label_row(labels, width),
          np.concatenate([renders[p] for p in order], 1)]
  if ground_truth:
    rows += [_label_row(["ground truth"] * len(order), width),
             np.concatenate([ground_truth.get(p, np.zeros_like(renders[p])) for p in order], 1)]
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


def _turntable(stage, config, poses, renderer, scene, cam0, log) -> None:
  yaws = [p.yaw_deg for p in poses if p.yaw_deg is not None] + [0.0]
  lo, hi = min(yaws), max(yaws)
  # There and back: the way back shows the same renders in reverse.
  frames = [renderer(scene, camera_lib.rotate_yaw(cam0, a)).rgb
            for a in np.linspace(lo, hi, config.output.turntable_frames)]
  frames += frames[::-1]
  fmt = config.output.turntable_format
  if fmt == "mp4":
    try:
      writers.save_mp4(stage.file("turntable.mp4"), frames)
    except RuntimeError as e:
      log(f"note: {e}; writing turntable.gif instead")
      fmt = "gif"
  if fmt == "gif":
    writers.save_gif(stage.file("turntable.gif"), frames)


def write_final(stage, config, view, poses, eval_poses, scene, renderer, initial_observed,
                cameras, log) -> dict:
  """scene.ply/.npz, cameras.json (and as Nerfstudio's transforms.json), views/, contact
  sheet, turntable, path video; returns the metrics
  dict (per-pose entries under "angles", keyed by `Pose.key`)."""
  ply.write_ply(stage.file("scene.ply"), gs.compact(scene))
  save_scene(stage.file("scene.npz"), scene)
  writers.save_json(stage.file("cameras.json"), cameras)
  per_angle, renders = {}, {}
  for pose in eval_poses:
    out = renderer(scene, pose.camera(view.camera))
    renders[pose] = out.rgb
    writers.save_png(stage.file("views", f"{pose.file_tag}.png"), out.rgb)
    per_angle[pose.key] = _pose_metrics(config, out, view.ground_truth.get(pose),
                                        initial_observed[pose])
  writers.save_png(stage.file("contact_sheet.png"),
                  contact_sheet(poses, renders, view.ground_truth))
  if config.output.turntable:
    _turntable(stage, config, poses, renderer, scene, view.camera, log)
  path_video.write_path_video(stage, config, poses, renderer, scene, view.camera, log)
  path_video.write_transforms(stage.file(path_video.TRANSFORMS_NAME), cameras)
  for a, e in per_angle.items():
    log(f"  pose {a:>6}: coverage {100 * e['coverage_before']:.1f}% -> "
        f"{100 * e['coverage_after']:.1f}%" +
        (f", PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.3f}" if "psnr" in e else ""))
  return {"angles": per_angle, "num_gaussians": gs.num_valid(scene),
          "caption_file": "caption.txt"}
