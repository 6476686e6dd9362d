"""The named stages of the FlashDreamer loop, each callable on its own (one pose).

  observe       (jitted)  scene at a pose -> render, coverage, hole mask, I0 re-projected
  complete_view (host)    inpaint the hole (prompt t0) and estimate / align its depth
  lift          (jitted)  predictor on the completed view -> keep hole pixels -> to world
                          -> written into free slots of the fixed-capacity scene
  fit           (jitted)  optimiser blocks over every frame so far (`optimise.loss`,
                          `optimise.optimizer`: L1 and Adam by default)

State between stages is a `RunState` (scene, frames, root key); stages return new values and
never mutate. Images are float32 [H, W, 3] in [0, 1], masks bool [H, W], depth float32 [H, W]
camera z in metres; cameras are `fd_jax.Camera` (OpenCV, world-to-camera; world = I0's
camera frame). Host stages take and return numpy; jitted stages take jax arrays.

Random streams (`Stream`): one `fold_in` id per stage, then the step index:
`stream_key(root, Stream.X, step)`; host backends get `host_seed(key)`. The same
`config.seed` therefore gives bit-identical runs, and no two (stage, step) pairs share a key.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import Callable, NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from fd_jax import backends
from fd_jax.completion import align
from fd_jax.completion import colour_fit
from fd_jax.completion import flash3d_checkpoint
from fd_jax.completion import masking
from fd_jax.completion import merge
from fd_jax.completion import optimise
from fd_jax.completion import predictor as predictor_lib
from fd_jax.completion import reproject
from fd_jax.completion.renderer import Renderer
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer

__all__ = ["Stream", "stream_key", "host_seed", "Frame", "RunState", "Observation",
           "CompletedView", "PREDICTORS", "make_predictor", "initial_scene", "start",
           "observe", "complete_view", "lift", "learning_rates", "fit"]


class Stream(enum.IntEnum):
  """`fold_in` ids of the random streams, one per stage (then `fold_in` of the step)."""

  INPAINT = 1  # step i: the inpainter's integer seed
  OPTIMISE = 2  # step i: frame sampling of the Adam block after merge i
  FINAL = 3  # step 0: the final Adam block


def stream_key(root: jax.Array, stream: Stream, step: int) -> jax.Array:
  return jax.random.fold_in(jax.random.fold_in(root, int(stream)), int(step))


def host_seed(key: jax.Array) -> int:
  """A plain int seed in [0, 2^31) for a host backend (diffusion, sampling VLMs)."""
  return int(jax.random.randint(key, (), 0, 2**31 - 1))


class Frame(NamedTuple):
  """A supervising view: the camera, its image [H, W, 3] (numpy), its loss weight and,
  for a lifted view, the centre (x, y) in pixels of the hole it filled (where the
  optimiser's crops of this frame look; None = anywhere)."""

  camera: camera_lib.Camera
  image: np.ndarray
  weight: float
  focus: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class RunState:
  """What passes between stages: the world-space scene (fixed capacity, validity mask),
  the frames that supervise it (I0 first) and the run's root PRNG key."""

  scene: gs.GaussianScene
  frames: tuple[Frame, ...]
  key: jax.Array


class Observation(NamedTuple):
  """`observe`'s output at one pose (numpy). `guided` is the render with observed pixels
  replaced by I0 re-projected where it saw them (`reprojected`); `guide` that re-projection."""

  rgb: np.ndarray  # [H, W, 3] the scene's render
  alpha: np.ndarray  # [H, W]
  depth: np.ndarray  # [H, W] expected depth / alpha
  observed: np.ndarray  # [H, W] bool, alpha > mask.alpha_threshold
  hole: np.ndarray  # [H, W] bool, not observed, dilated by mask.dilate_px: to inpaint
  guided: np.ndarray  # [H, W, 3]
  guide: np.ndarray  # [H, W, 3]
  reprojected: np.ndarray  # [H, W] bool (all False when reproject.enabled is off)


class CompletedView(NamedTuple):
  """`complete_view`'s output: the inpainted image, its depth, and the depth fit (s, b)."""

  image: np.ndarray  # [H, W, 3]
  depth: np.ndarray  # [H, W]
  depth_fit: tuple[float, float] | None


# --- predictors and R0 -----------------------------------------------------------------

def _geometric(c):
  return predictor_lib.GeometricPredictor(
      scale_factor=c.predictor.scale_factor, thickness=c.predictor.thickness,
      opacity=c.predictor.opacity, sh_degree=c.predictor.sh_degree,
      second_layer=c.predictor.second_layer,
      second_layer_offset=c.predictor.second_layer_offset,
      second_layer_opacity=c.predictor.second_layer_opacity,
      second_layer_scale_factor=c.predictor.second_layer_scale_factor,
      second_layer_edge_ratio=c.predictor.second_layer_edge_ratio)


# The predictors join the backends' table (`fd_jax.backends.register`, kind "predictor"),
# so one lookup, one error message and one `register` serve every stage.
backends.register("predictor", "geometric", _geometric)
backends.register("predictor", "flash3d",  # learned; needs predictor.params
                  flash3d_checkpoint.predictor_from_config)
PREDICTORS: dict[str, Callable] = backends.registered("predictor")


def make_predictor(config):
  """The `GaussianPredictor` named by `config.predictor.backend`."""
  return backends.build("predictor", config)


def initial_scene(config, view, predict, depth_backend=None):
  """R0 in world coordinates (= I0's camera frame) and the depth of I0 it was placed on.

  I0's depth: with `depth.input_backend=model` the depth backend's estimate (made from
  the config when `depth_backend` is None), else the given / ground-truth depth, else
  (`constant`) a plane at `depth.constant`. With `r0_fit.iters` > 0 its colours are then
  fitted to I0 between pixel centres (`fd_jax.completion.colour_fit`).
  """
  if config.depth.input_backend == "model":
    if depth_backend is None:
      depth_backend = backends.build("depth", config)
    depth0 = np.asarray(depth_backend(view.image), np.float32)
  else:
    depth0 = view.depth
  if depth0 is None:
    depth0 = backends.ConstantDepth(config.depth.constant)(view.image)
  scene = merge.to_world(predict(view.image, depth0, view.camera), view.camera)
  scene, _ = colour_fit.fit_colours(scene, view.camera, view.image,
                                    colour_fit.from_config(config))
  return scene, depth0


def start(config, view, scene0, *, capacity: int) -> RunState:
  """The state before the first pose: R0 in a scene of `capacity` slots (the schedule's
  bound: fixed for the run so the jitted stages compile once), supervised by I0."""
  return RunState(scene=gs.compact(scene0, capacity=merge.capacity_for(capacity)),
                  frames=(Frame(view.camera, view.image,
                                float(config.optimise.input_frame_weight)),),
                  key=jax.random.PRNGKey(int(config.seed)))


# --- observe ---------------------------------------------------------------------------


def _observe(scene, cam, image0, depth0, cam0, *, render_kwargs, threshold, dilate_px,
             reproject_enabled, rel_tol):
  out = rasterizer.render(scene, cam, **render_kwargs)
  observed = masking.coverage_mask(out.alpha, threshold=threshold)
  hole = masking.dilate(~observed, pixels=dilate_px)
  if reproject_enabled:  # observed pixels from I0 itself where it saw them
    guide, ok = reproject.backward_warp(image0, depth0, cam0, out.depth, cam, rel_tol=rel_tol)
    ok = ok & observed
  else:
    guide, ok = out.rgb, jnp.zeros_like(observed)
  guided = jnp.where(ok[..., None], guide, out.rgb)
  return Observation(out.rgb, out.alpha, out.depth, observed, hole, guided, guide,
                     ok), out.overflow


def observe(config, renderer: Renderer, scene: gs.GaussianScene, cam: camera_lib.Camera,
            view, depth0) -> Observation:
  """Renders `scene` at `cam`, masks it and re-projects I0 (`view.image` on `depth0` at
  `view.camera`) into what it saw. One jitted program per (size, capacity, settings).
  It renders at the size's last planned capacity and plans (and renders again) only when
  that overflows, as `Renderer.__call__` does: planning projects the whole scene."""
  settings = dict(threshold=float(config.mask.alpha_threshold),
                  dilate_px=int(config.mask.dilate_px),
                  reproject_enabled=bool(config.reproject.enabled),
                  rel_tol=float(config.reproject.rel_tol))

  def run(cap):
    key = (cam.width, cam.height, cap, tuple(sorted(settings.items())))
    fn = renderer.compiled("observe", key, lambda: jax.jit(functools.partial(
        _observe, render_kwargs=renderer.render_kwargs(cap), **settings)))
    return fn(scene, cam, jnp.asarray(view.image), jnp.asarray(depth0), view.camera)

  cap = renderer.planned(cam.width, cam.height)
  out, overflow = run(cap) if cap is not None else (None, 1)
  if int(overflow):
    out, _ = run(renderer.capacity(scene, [cam]))
  return Observation(*(np.asarray(x) for x in out))


# --- complete the view (host) ----------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _aligner(fit_shift: bool, iters: int):
  return jax.jit(functools.partial(align.align_depth, fit_shift=fit_shift, iters=iters))


def complete_view(config, inpainter, depth_backend, obs: Observation, *, prompt: str,
                  seed: int) -> CompletedView:
  """Inpaints `obs.hole` of `obs.guided` guided by `prompt`, then the depth of the result
  (`depth_backend`, given the render's depth on observed pixels), aligned to the scene's
  depth on observed pixels when `depth.align` (a jitted robust fit). Numpy in and out."""
  completed = inpainter(obs.guided, obs.hole, prompt=prompt, seed=seed)
  # The dilated seam band keeps what I0 saw there.
  completed = np.where(obs.reprojected[..., None], obs.guide, completed).astype(np.float32)
  observed = obs.observed & ~obs.hole
  depth = np.asarray(depth_backend(completed, rendered_depth=obs.depth, observed=observed),
                     np.float32)
  fit = None
  if config.depth.align:
    depth, (s, b) = _aligner(bool(config.depth.align_shift), int(config.depth.align_iters))(
        jnp.asarray(depth), jnp.asarray(obs.depth), jnp.asarray(observed))
    depth, fit = np.asarray(depth), (float(s), float(b))
  return CompletedView(completed, depth, fit)


# --- lift ------------------------------------------------------------------------------


def _place(scene, new, hole, cam, border):
  kept = merge.keep_pixels(new, hole, border=border)  # a predictor's border band is dropped
  return gs.append_into_capacity(scene, merge.to_world(kept, cam))


_place_jit = jax.jit(_place, static_argnames="border")


def lift(state: RunState, predict, view: CompletedView, cam: camera_lib.Camera,
         hole: np.ndarray, *, downsample: int = 1) -> tuple[RunState, int]:
  """Runs the predictor on the completed view, keeps the Gaussians of `hole` pixels, moves
  them to world space and writes them into free slots of the scene; the completed view
  joins the frames. Returns the new state and the number of Gaussians added.

  `downsample` d > 1 lifts the view at 1/d of its resolution (image area-averaged, depth
  nearest, a block is a hole when any of its pixels is): d^2 fewer, d times wider
  Gaussians for inpainted fills, which carry little fine detail. The frame keeps the
  full-resolution image.

  Gaussians of the predictor's `border` band (Flash3D's padding) are dropped: they lie
  outside the new view, where no frame constrains them. The predictor runs its own
  jitted program (Flash3D passes its weights as arguments, so
  they are not baked into a program as constants); placing is one jitted program per
  scene capacity. The capacity grows on the host only when the new Gaussians do not fit
  (never with `start`'s bound).
  """
  hole = np.asarray(hole)
  image, depth, lift_cam, keep = view.image, view.depth, cam, hole
  if downsample > 1:
    size = (max(1, cam.width // downsample), max(1, cam.height // downsample))
    image = cv2.resize(np.asarray(image, np.float32), size, interpolation=cv2.INTER_AREA)
    depth = cv2.resize(np.asarray(depth, np.float32), size, interpolation=cv2.INTER_NEAREST)
    keep = cv2.resize(keep.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0
    lift_cam = camera_lib.resize(cam, *size)
  new = predict(image, depth, lift_cam)
  b = int(predict.border)
  added = int(keep.sum()) * (
      new.capacity // ((keep.shape[0] + 2 * b) * (keep.shape[1] + 2 * b)))
  scene = _place_jit(merge.with_room(state.scene, added), new, jnp.asarray(keep), lift_cam,
                     border=b)
  ys, xs = np.nonzero(hole)
  focus = (float(xs.mean()) + 0.5, float(ys.mean()) + 0.5) if xs.size else None
  return dataclasses.replace(state, scene=scene, frames=state.frames + (
      Frame(cam, view.image, 1.0, focus),)), added


# --- fit -------------------------------------------------------------------------------


def learning_rates(optimise_cfg, geometry: bool = True) -> tuple[tuple[str, float], ...]:
  """`OptimiseSettings.lrs` from `config.optimise`; `geometry=False` zeroes the means',
  rotations' and scales' rates (colours and opacities only)."""
  o, g = optimise_cfg, float(geometry)
  return (("means", o.lr_means * g), ("quats", o.lr_quats * g),
          ("log_scales", o.lr_log_scales * g), ("opacity_logits", o.lr_opacity),
          ("sh", o.lr_sh))


def fit(config, renderer: Renderer, state: RunState, *, iters: int, key: jax.Array,
        n_slots: int, newest: int = -1, frames_per_iter: int | None = None,
        geometry: bool = True, log: Callable[[str], None] = lambda m: None) -> RunState:
  """`iters` Adam steps (one jitted, buffer-donating step each) over the state's frames,
  padded with zero-weight slots to `n_slots` so the program compiles once per run.
  `geometry=False` freezes means, rotations and scales (learning rate 0): colours and
  opacities only. Frames over `optimise.crop_pixels` pixels are scored in windows of at
  most that many (`optimise.crop_size`; a lifted frame's windows contain its hole's
  centre).
  `newest`: the frame index every sampled batch includes (-1: none)."""
  cams = [f.camera for f in state.frames]
  c0 = cams[0]
  o = config.optimise
  crop = optimise.crop_size(c0.width, c0.height, int(o.crop_pixels), renderer.tile_size)
  # A window's capacities (from its frame's tile loads) are a fraction of the frame's:
  # the intersection list, and the depth sort over the Gaussians that touch it, shrink.
  # The last planned capacity is used until a step overflows it (planning projects the
  # whole scene at every frame): that step changes nothing, the capacity is planned
  # again and the step repeated, so the result is the one a fresh plan would give.
  window = crop if crop[0] else None

  def step_for(cap):
    settings = optimise.OptimiseSettings(
        lrs=learning_rates(o, geometry),
        width=c0.width, height=c0.height, tile_size=renderer.tile_size, eps2d=renderer.eps2d,
        tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections,
        frames_per_iter=int(o.frames_per_iter if frames_per_iter is None else frames_per_iter),
        background=renderer.background,
        crop_width=crop[0], crop_height=crop[1], max_visible=cap.max_visible,
        visible_only=bool(o.visible_only), skip_overflow=True,
        loss=str(o.loss), optimizer=str(o.optimizer), ssim_weight=float(o.ssim_weight))
    return renderer.optimise_step(settings, c0.K)

  cap = (renderer.planned(c0.width, c0.height, window)
         or renderer.capacity(state.scene, cams, window=window))
  pad = n_slots - len(state.frames)
  first = state.frames[0]
  targets = np.stack([f.image for f in state.frames] + [first.image] * pad)
  views = np.stack([np.asarray(c.viewmat) for c in cams] + [np.asarray(c0.viewmat)] * pad)
  weights = np.array([f.weight for f in state.frames] + [0.0] * pad, np.float32)
  focus = np.array([f.focus if f.focus is not None else (-1.0, -1.0) for f in state.frames]
                   + [(-1.0, -1.0)] * pad, np.float32)
  frames = optimise.Frames(jnp.asarray(targets), jnp.asarray(views), jnp.asarray(weights),
                           jnp.int32(newest), jnp.asarray(focus))
  optimiser, step = step_for(cap)
  # The step donates its scene buffers; a copy keeps `state` valid for the caller.
  scene = jax.tree_util.tree_map(jnp.copy, state.scene)
  opt_state = optimiser.init(optimise.trainable(scene))
  it = 0
  while it < iters:
    scene, opt_state, aux = step(scene, opt_state, frames, jax.random.fold_in(key, it))
    dropped = int(aux["overflow"])
    if dropped:  # skipped: plan for the scene as it is now, repeat with the new capacity
      grown = renderer.capacity(scene, cams, window=window)
      if grown != cap:
        cap = grown
        optimiser, step = step_for(cap)
        continue
    if (it + 1) % int(o.log_every) == 0 or it + 1 == iters or dropped:
      log(f"    optimise {it + 1}/{iters}: {'L1' if o.loss == 'l1' else o.loss} "
          f"{float(aux['loss']):.4f}"
          + (f"  (overflow {dropped}: step skipped)" if dropped else ""))
    it += 1
  return dataclasses.replace(state, scene=scene)
