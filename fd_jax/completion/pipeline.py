"""The FlashDreamer runner: one image in, a completed Gaussian scene out.

Data flow (host stages at the edges, jitted pure functions in the middle):
  I0 --predictor--> R0 (world = I0's camera frame)
  for each pose g_i (fd_jax.completion.schedule):  render R_{i-1} at g_i -> (I'_i, alpha, depth) -> hole mask
    -> inpaint (prompt t0) -> I_i -> depth (rendered + completed, aligned)
    -> predictor(I_i) -> keep hole pixels -> to world -> merge -> Adam over all frames.
  Outputs go to a staged workdir (see `fd_jax.data.io.StagedWorkdir`).
"""

from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax import backends
from fd_jax.completion import (
  align,
  flash3d_checkpoint,
  masking,
  merge,
  optimise,
  reproject,
)
from fd_jax.completion import predictor as predictor_lib
from fd_jax.completion import schedule as schedule_lib
from fd_jax.data import inputs
from fd_jax.data import io as io_lib
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics
from fd_jax.render import camera as camera_lib
from fd_jax.render import gaussians as gs
from fd_jax.render import ply, rasterizer

__all__ = ["validate_config", "run", "complete", "Completion", "Renderer", "make_predictor",
           "initial_scene", "PREDICTORS"]

PREDICTORS = {
    "geometric": lambda c: predictor_lib.GeometricPredictor(
        scale_factor=c.predictor.scale_factor, thickness=c.predictor.thickness,
        opacity=c.predictor.opacity, sh_degree=c.predictor.sh_degree,
        second_layer=c.predictor.second_layer,
        second_layer_offset=c.predictor.second_layer_offset,
        second_layer_opacity=c.predictor.second_layer_opacity),
    "flash3d": lambda c: flash3d_checkpoint.predictor_from_config(c),  # needs predictor.params
}


def validate_config(config) -> None:
  """Checks everything that can be checked before any work or output."""
  schedule_lib.poses_from_config(config.schedule)
  for registry, kind, name in (
      (backends.CAPTIONERS, "caption", config.caption.backend),
      (backends.INPAINTERS, "inpaint", config.inpaint.backend),
      (backends.DEPTH_ESTIMATORS, "depth", config.depth.backend),
      (PREDICTORS, "predictor", config.predictor.backend)):
    backends.check_backend_name(registry, kind, name)
  if config.depth.input_backend not in ("auto", "constant", "model"):
    raise UserError(f"depth.input_backend {config.depth.input_backend!r} is unknown; use auto, "
                    "constant or model")
  if config.depth.input_backend == "model" and config.depth.backend == "rendered":
    raise UserError("depth.input_backend=model estimates I0's depth with depth.backend, which "
                    "is 'rendered' (it needs a scene); set e.g. "
                    "--config.depth.backend=transformers_depth")
  if not float(config.output.eval_backward) >= 0:
    raise UserError(f"output.eval_backward must be >= 0 metres, got {config.output.eval_backward}")
  if config.output.turntable_format not in ("mp4", "gif"):
    raise UserError(f"output.turntable_format {config.output.turntable_format!r} is unknown; "
                    "use mp4 or gif")
  if config.input.width <= 0 or config.input.height <= 0:
    raise UserError(f"working size {config.input.width}x{config.input.height} must be positive")


class _Log:
  """Progress to stdout and to log.txt in the staging folder."""

  def __init__(self, path):
    self.lines = []
    self.path = path
    self.t0 = time.perf_counter()

  def __call__(self, msg):
    line = f"[{time.perf_counter() - self.t0:7.1f}s] {msg}"
    print(line, flush=True)
    self.lines.append(line)

  def save(self):
    with io_lib.atomic_write(self.path, "w") as f:
      f.write("\n".join(self.lines) + "\n")


class Renderer:
  """Renders a scene at a camera, planning (bucketed) capacities on the host.

  `renderer(scene, camera)` returns the rasterizer output as numpy (rgb [H, W, 3],
  alpha [H, W], depth [H, W]); compiled functions are cached per image size and
  capacity, and capacities only grow, so repeated calls reuse them.
  """

  def __init__(self, config):
    self.tile_size = int(config.render.tile_size)
    self.eps2d = float(config.render.eps2d)
    self.margin = float(config.render.capacity_margin)
    self.background = jnp.asarray(config.render.background, jnp.float32)
    self._jitted = {}
    self._steps = {}
    self._caps = {}  # (width, height) -> Capacity

  def capacity(self, scene, cameras):
    """Capacity for these cameras (of one size); per image size it only grows, so
    compiled functions are reused."""
    means, quats, scales, opacities, _ = gs.activated(scene)
    caps = [rasterizer.plan_capacity(means, quats, scales, opacities, c.viewmat, c.K,
                                     width=c.width, height=c.height, tile_size=self.tile_size,
                                     eps2d=self.eps2d)
            for c in cameras]
    need = rasterizer.Capacity(max(c.max_intersections for c in caps),
                               max(c.tile_capacity for c in caps))
    size = (cameras[0].width, cameras[0].height)
    cap = self._caps.get(size, rasterizer.Capacity(0, 0))
    if need.max_intersections > cap.max_intersections or (
        need.tile_capacity > cap.tile_capacity):
      cap = rasterizer.Capacity(
          max(cap.max_intersections, int(need.max_intersections * self.margin)),
          max(cap.tile_capacity, int(need.tile_capacity * self.margin)))
      self._caps[size] = cap
    return cap

  def optimise_step(self, settings, K):
    if settings not in self._steps:
      self._steps[settings] = optimise.make_optimise_step(settings, K)
    return self._steps[settings]

  def __call__(self, scene, cam):
    cap = self.capacity(scene, [cam])
    key = (cam.width, cam.height, cap)
    if key not in self._jitted:
      self._jitted[key] = jax.jit(lambda s, c: rasterizer.render(
          s, c, background=self.background, tile_size=self.tile_size, eps2d=self.eps2d,
          tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections))
    out = self._jitted[key](scene, cam)
    return jax.tree_util.tree_map(np.asarray, out)


def _optimise(config, renderer, scene, frames_list, key, log, iters, *, n_slots, newest=-1,
              frames_per_iter=None):
  """`iters` Adam steps over `frames_list` padded to `n_slots` (fixed: no retracing)."""
  cams = [c for c, _, _ in frames_list]
  cap = renderer.capacity(scene, cams)
  c0 = cams[0]
  o = config.optimise
  settings = optimise.OptimiseSettings(
      lrs=(("means", o.lr_means), ("quats", o.lr_quats), ("log_scales", o.lr_log_scales),
           ("opacity_logits", o.lr_opacity), ("sh", o.lr_sh)),
      width=c0.width, height=c0.height, tile_size=renderer.tile_size, eps2d=renderer.eps2d,
      tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections,
      frames_per_iter=int(o.frames_per_iter if frames_per_iter is None else frames_per_iter),
      background=tuple(config.render.background))
  pad = n_slots - len(frames_list)
  targets = np.stack([t for _, t, _ in frames_list] + [frames_list[0][1]] * pad)
  views = np.stack([np.asarray(c.viewmat) for c in cams] + [np.asarray(c0.viewmat)] * pad)
  weights = np.array([w for _, _, w in frames_list] + [0.0] * pad, np.float32)
  frames = optimise.Frames(jnp.asarray(targets), jnp.asarray(views), jnp.asarray(weights),
                           jnp.int32(newest))
  optimiser, step = renderer.optimise_step(settings, c0.K)
  opt_state = optimiser.init(optimise.trainable(scene))
  for it in range(iters):
    scene, opt_state, aux = step(scene, opt_state, frames, jax.random.fold_in(key, it))
    if (it + 1) % int(o.log_every) == 0 or it + 1 == iters:
      log(f"    optimise {it + 1}/{iters}: L1 {float(aux['loss']):.4f}"
          + (f"  (overflow {int(aux['overflow'])})" if int(aux["overflow"]) else ""))
  return scene


@dataclasses.dataclass(frozen=True)
class Completion:
  """What `complete` returns: the metrics dict, the final scene (world = I0's camera
  frame), the input-only scene R0 it started from and the input view."""

  metrics: dict
  scene: gs.GaussianScene
  initial_scene: gs.GaussianScene
  view: inputs.InputView


def make_predictor(config):
  """The `GaussianPredictor` named by `config.predictor.backend`."""
  backends.check_backend_name(PREDICTORS, "predictor", config.predictor.backend)
  return PREDICTORS[config.predictor.backend](config)


def initial_scene(config, view, predict, depth_backend=None):
  """R0 in world coordinates and the depth of I0 it was placed on.

  I0's depth: with `depth.input_backend=model` the depth backend's estimate (made from
  the config when `depth_backend` is None), else the given / ground-truth depth, else
  (`constant`) a plane at `depth.constant`.
  """
  if config.depth.input_backend == "model":
    if depth_backend is None:
      depth_backend = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth",
                                            config.depth.backend, config)
    depth0 = np.asarray(depth_backend(view.image), np.float32)
  else:
    depth0 = view.depth
  if depth0 is None:
    depth0 = backends.ConstantDepth(config.depth.constant)(view.image)
  return merge.to_world(predict(view.image, depth0, view.camera), view.camera), depth0


def run(config, workdir: str) -> dict:
  """Runs the whole job; returns the metrics dict. Raises UserError for bad input."""
  return complete(config, workdir).metrics


def complete(config, workdir: str, *, renderer: Renderer | None = None) -> Completion:
  """Runs the whole job, writes the workdir, returns metrics and the final scene.

  `renderer`: a `Renderer` of the same render settings to reuse (its compiled
  functions carry over between runs, e.g. the scenes of an evaluation).
  """
  validate_config(config)
  poses = schedule_lib.poses_from_config(config.schedule)
  t = time.perf_counter()
  view = inputs.load_input(config.input, _evaluation_poses(config, poses))
  if view.depth is None and config.depth.input_backend == "auto":
    raise UserError("no depth for the input image: pass --config.input.depth=FILE, "
                    "--config.depth.input_backend=constant, or =model with a learned "
                    "depth.backend")
  caption_backend = backends.make_backend(backends.CAPTIONERS, "caption",
                                          config.caption.backend, config)
  inpainter = backends.make_backend(backends.INPAINTERS, "inpaint", config.inpaint.backend,
                                    config)
  depth_backend = backends.make_backend(backends.DEPTH_ESTIMATORS, "depth",
                                        config.depth.backend, config)
  predict = make_predictor(config)
  input_s = time.perf_counter() - t  # loading, preprocessing, ground-truth views
  stage = io_lib.StagedWorkdir(workdir)
  try:
    result, scene, scene0 = _run(config, view, poses, caption_backend, inpainter,
                                 depth_backend, predict, stage, input_s,
                                 renderer or Renderer(config))
    stage.commit()
    return Completion(result, scene, scene0, view)
  except BaseException:
    stage.discard()
    raise


def _run(config, view, poses, caption_backend, inpainter, depth_backend, predict, stage,
         input_s, renderer):
  log = _Log(stage.file("log.txt"))
  timing = {"input": input_s}
  root = jax.random.PRNGKey(int(config.seed))
  t = time.perf_counter()
  io_lib.save_json(stage.file("config.json"), json.loads(config.to_json_best_effort()))
  prompt = caption_backend(view.image, image_name=view.name)
  with io_lib.atomic_write(stage.file("caption.txt"), "w") as f:
    f.write(prompt + "\n")
  log(f"input {view.name} {view.camera.width}x{view.camera.height}; caption: {prompt!r}")
  timing["caption"] = time.perf_counter() - t

  t = time.perf_counter()
  cam0 = view.camera
  scene, depth0 = initial_scene(config, view, predict, depth_backend)
  scene0 = scene
  per_pixel = scene.capacity // (cam0.width * cam0.height)  # Gaussians per pixel
  timing["predict"] = time.perf_counter() - t
  frames = [(cam0, view.image, float(config.optimise.input_frame_weight))]
  # Coverage of the input-only scene R0 at every pose (metrics' "before" and "observed").
  initial_observed = {
      p: np.asarray(masking.coverage_mask(renderer(scene, p.camera(cam0)).alpha,
                                          threshold=config.mask.alpha_threshold))
      for p in _evaluation_poses(config, poses)}
  # Reserve room for every Gaussian the schedule can add (at most R0's hole at each
  # pose), so the jitted renderers and the optimiser step compile about once.
  bound = gs.num_valid(scene) + per_pixel * sum(int((~initial_observed[p]).sum()) for p in poses)
  scene = gs.compact(scene, capacity=merge.capacity_for(bound))
  timing.update(render=0.0, inpaint=0.0, depth=0.0, merge=0.0, optimise=0.0)
  for i, pose in enumerate(poses, start=1):
    cam = pose.camera(cam0)
    t = time.perf_counter()
    out = renderer(scene, cam)
    observed = masking.coverage_mask(out.alpha, threshold=config.mask.alpha_threshold)
    hole = np.asarray(masking.hole_mask(out.alpha, threshold=config.mask.alpha_threshold,
                                        dilate_px=config.mask.dilate_px))
    log(f"step {i}/{len(poses)} pose {pose.file_tag}: coverage {100 * float(np.mean(observed)):.1f}%")

    base, ok = out.rgb, None
    if config.reproject.enabled:  # observed pixels from I0 itself where it saw them
      guide, ok = reproject.backward_warp(view.image, depth0, cam0, out.depth, cam,
                                          rel_tol=config.reproject.rel_tol)
      guide, ok = np.asarray(guide), np.asarray(ok) & np.asarray(observed)
      base = np.where(ok[..., None], guide, out.rgb).astype(np.float32)
      log(f"    re-projected I0 into {100 * float(np.mean(ok)):.1f}% of the view")
    timing["render"] += time.perf_counter() - t

    t = time.perf_counter()
    seed = int(jax.random.randint(jax.random.fold_in(root, 1000 + i), (), 0, 2**31 - 1))
    completed = inpainter(base, hole, prompt=prompt, seed=seed)
    if ok is not None:  # the dilated seam band keeps what I0 saw there
      completed = np.where(ok[..., None], guide, completed).astype(np.float32)
    timing["inpaint"] += time.perf_counter() - t

    t = time.perf_counter()
    observed_np = np.asarray(observed) & ~hole
    new_depth = depth_backend(completed, rendered_depth=out.depth, observed=observed_np)
    if config.depth.align:
      new_depth, (s, b) = align.align_depth(jnp.asarray(new_depth), jnp.asarray(out.depth),
                                            jnp.asarray(observed_np),
                                            fit_shift=config.depth.align_shift,
                                            iters=config.depth.align_iters)
      new_depth = np.asarray(new_depth)
      log(f"    depth aligned: scale {float(s):.4f} shift {float(b):+.4f}")
    timing["depth"] += time.perf_counter() - t

    t = time.perf_counter()
    new = merge.keep_pixels(predict(completed, new_depth, cam), jnp.asarray(hole))
    scene = merge.merge(scene, merge.to_world(new, cam))
    frames.append((cam, completed, 1.0))
    timing["merge"] += time.perf_counter() - t
    log(f"    merged {int(hole.sum())} new Gaussians -> {gs.num_valid(scene)} total")
    tag = f"{i:02d}_{pose.file_tag}"
    io_lib.save_png(stage.file("steps", f"{tag}_render.png"), out.rgb)
    io_lib.save_png(stage.file("steps", f"{tag}_mask.png"), ~hole)
    io_lib.save_png(stage.file("steps", f"{tag}_inpainted.png"), completed)

    if config.optimise.enabled and config.optimise.iters > 0:
      t = time.perf_counter()
      newest = len(frames) - 1 if config.optimise.always_newest else -1
      scene = _optimise(config, renderer, scene, frames, jax.random.fold_in(root, i), log,
                        int(config.optimise.iters), n_slots=len(poses) + 1, newest=newest)
      timing["optimise"] += time.perf_counter() - t

  if config.optimise.enabled and config.optimise.final_iters > 0:
    t = time.perf_counter()
    log(f"final optimisation over all {len(frames)} frames")
    scene = _optimise(config, renderer, scene, frames, jax.random.fold_in(root, 999), log,
                      int(config.optimise.final_iters), n_slots=len(poses) + 1,
                      frames_per_iter=int(config.optimise.final_frames_per_iter))
    timing["optimise"] += time.perf_counter() - t

  t = time.perf_counter()
  result = _write_outputs(config, view, poses, scene, renderer, initial_observed, stage, log)
  timing["outputs"] = time.perf_counter() - t
  result["timing_s"] = {k: round(v, 2) for k, v in timing.items()}
  result["timing_s"]["total"] = round(sum(timing.values()), 2)
  io_lib.save_json(stage.file("metrics.json"), result)
  log(f"done in {result['timing_s']['total']:.1f}s; outputs in {stage.workdir}")
  log.save()
  return result, scene, scene0


def _write_outputs(config, view, poses, scene, renderer, initial_observed, stage, log):
  cam0 = view.camera
  final = gs.compact(scene)
  ply.write_ply(stage.file("scene.ply"), final)
  io_lib.save_npz(stage.file("scene.npz"), sh_degree=final.sh_degree,
                  **{k: getattr(final, k) for k in ("means", "quats", "log_scales",
                                                    "opacity_logits", "sh", "valid")})
  per_angle = {}
  renders = {}
  for pose in _evaluation_poses(config, poses):
    out = renderer(scene, pose.camera(cam0))
    renders[pose] = out.rgb
    io_lib.save_png(stage.file("views", f"{pose.file_tag}.png"), out.rgb)
    observed = np.asarray(masking.coverage_mask(out.alpha,
                                                threshold=config.mask.alpha_threshold))
    entry = {"coverage_before": float(np.mean(initial_observed[pose])),
             "coverage_after": float(np.mean(observed))}
    truth = view.ground_truth.get(pose)
    if truth is not None:
      seen = initial_observed[pose]  # pixels the input-only scene R0 already covered
      entry["psnr"] = float(metrics.psnr(out.rgb, truth))
      entry["ssim"] = float(metrics.ssim(out.rgb, truth))
      entry["psnr_observed"] = float(metrics.psnr(out.rgb, truth, seen))
      entry["psnr_hole"] = float(metrics.psnr(out.rgb, truth, ~seen))
    per_angle[pose.key] = entry
  _contact_sheet(stage, view, poses, renders)
  if config.output.turntable:
    yaws = [p.yaw_deg for p in poses] + [0.0]
    lo, hi = min(yaws), max(yaws)
    sweep = np.concatenate([np.linspace(lo, hi, config.output.turntable_frames),
                            np.linspace(hi, lo, config.output.turntable_frames)])
    frames = [renderer(scene, camera_lib.rotate_yaw(cam0, a)).rgb for a in sweep]
    fmt = config.output.turntable_format
    if fmt == "mp4":
      try:
        io_lib.save_mp4(stage.file("turntable.mp4"), frames)
      except RuntimeError as e:
        log(f"note: {e}; writing turntable.gif instead")
        fmt = "gif"
    if fmt == "gif":
      io_lib.save_gif(stage.file("turntable.gif"), frames)
  for a, e in per_angle.items():
    log(f"  pose {a:>6}: coverage {100 * e['coverage_before']:.1f}% -> "
        f"{100 * e['coverage_after']:.1f}%" +
        (f", PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.3f}" if "psnr" in e else ""))
  return {"angles": per_angle, "num_gaussians": gs.num_valid(scene), "caption_file": "caption.txt"}


def _evaluation_poses(config, poses):
  return schedule_lib.evaluation_poses(poses, backward_m=float(config.output.eval_backward))


def _contact_sheet(stage, view, poses, renders):
  order = schedule_lib.evaluation_poses(poses)  # the visited poses only
  rows = [np.concatenate([renders[a] for a in order], 1)]
  if view.ground_truth:
    rows.append(np.concatenate([view.ground_truth.get(a, np.zeros_like(renders[a]))
                                for a in order], 1))
  io_lib.save_png(stage.file("contact_sheet.png"), np.concatenate(rows, 0))
