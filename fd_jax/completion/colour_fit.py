"""R0's colours fitted to I0 between pixel centres (a supersampled deconvolution).

Why. A per-pixel predictor gives each Gaussian its pixel's colour. At I0's own camera a
pixel centre sees its Gaussian and a little of its neighbours; between centres, which a
moved camera samples everywhere, it sees a depth-ordered blend of nearby Gaussians: a
coarser reconstruction of the image than bilinear interpolation. The exact 2D baseline
`warp_depth_2d` (a normalised tent splat, i.e. bilinear interpolation of I0) scored
2.3-3.0 dB above R0 on the pixels both show, in the interior of surfaces, not at their
edges (docs/results.md "R0's colour fit").

What. The Gaussians' geometry and opacities stay; their colours (the SH DC term; higher
bands untouched) are the least-squares solution of

  |render(scene, camera) - I0|^2 + |render(scene, camera_s) - up_s(I0)|^2

where camera_s is I0's camera at `supersample` x the resolution (`camera.resize`) and
up_s(I0) is I0 upsampled to it by `interpolation` (OpenCV's bicubic by default, clipped
to [0, 1], or bilinear; both pixel-centre aligned like `camera.resize`). Both terms are
means over their pixels. The render is affine in the colours, so this is a linear
least-squares problem; Adam on it converges in a few tens of steps from the predicted
colours (a good start: they are I0). The first term keeps the render at I0 exact, the
second makes the reconstruction between centres the bicubic one, as far as depth-ordered
Gaussians can. Bicubic rather than bilinear because it is the better reconstruction of a
photograph (the bicubic homography warp is 2.4-2.6 dB above the bilinear one on the
synthetic rooms, `benchmarks/seen_region_bench.py`), and R0 can follow it: on the path
suite's shared pixels the bicubic target gives 0.2-0.55 dB more than the bilinear one.

Tie order. On a plane facing I0 the Gaussians tie in depth at I0's camera, and the
rasterizer's sort breaks the tie one fixed way; colours fitted there are fitted to that
order, and a rotation one way keeps it while the other way reverses it (measured: yaw +20
gains 1.4 dB, yaw -20 0.4). With `turn_deg` > 0 the supersampled term is two views yawed by
+-turn_deg (I0 warped to each by the rotation's exact homography), which set the horizontal
order both ways, for 60 % more time (docs/results.md "R0's colour fit"). Off by default:
found after the benchmarks of the default were measured, so not in them.

Shapes: image [H, W, 3] float32 in [0, 1]; the scene in world coordinates (`camera`'s
viewmat maps it to I0's camera); returns the scene with `sh[:, 0]` replaced and the
per-step losses [iters] (numpy).

The fit is a pure function of its inputs, and the evaluation completes one room along
several paths, each run starting from the same R0: the last `MEMO_SIZE` results are kept
per process, keyed by a digest of every input (the scene's leaves, the camera, the image,
the settings), so those runs pay for one fit (`fit_colours(..., memo=False)` skips it).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import optax

from fd_jax.completion import reproject
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer

__all__ = ["ColourFit", "INTERPOLATIONS", "from_config", "check_config", "fit_colours"]


@dataclasses.dataclass(frozen=True)
class ColourFit:
  """Plain, hashable settings (config.r0_fit plus config.render's)."""

  iters: int  # Adam steps; 0 = off
  supersample: int  # integer factor >= 2 of the second term's resolution
  interpolation: str  # of the upsampled target: "cubic" or "linear" (INTERPOLATIONS)
  turn_deg: float  # two supersampled views yawed by +- this (0: one view, not turned)
  lr: float  # Adam learning rate of the SH DC coefficients
  eps2d: float
  tile_size: int
  background: tuple
  capacity_margin: float = 1.5


INTERPOLATIONS = {"cubic": cv2.INTER_CUBIC, "linear": cv2.INTER_LINEAR}


def check_config(fit_cfg) -> None:
  """`config.r0_fit`, checked before any work (one-line UserErrors)."""
  iters, ss, lr = fit_cfg.iters, fit_cfg.supersample, fit_cfg.lr
  if isinstance(iters, bool) or not isinstance(iters, int) or iters < 0:
    raise UserError(f"r0_fit.iters={iters!r} must be an integer >= 0 (0 turns the fit off)")
  if isinstance(ss, bool) or not isinstance(ss, int) or ss < 2:
    raise UserError(f"r0_fit.supersample={ss!r} must be an integer >= 2 (the factor of "
                    "the resolution the reconstruction between pixel centres is fitted at)")
  if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0:
    raise UserError(f"r0_fit.lr={lr!r} must be a positive number")
  turn = fit_cfg.turn_deg
  if isinstance(turn, bool) or not isinstance(turn, (int, float)) or not 0 <= turn <= 10:
    raise UserError(f"r0_fit.turn_deg={turn!r} must be a number of degrees in [0, 10] (the "
                    "turn of the supersampled views; 0 = one view, not turned)")
  if fit_cfg.interpolation not in INTERPOLATIONS:
    raise UserError(f"r0_fit.interpolation={fit_cfg.interpolation!r} is unknown; use "
                    f"{' or '.join(INTERPOLATIONS)}")


def from_config(config) -> ColourFit:
  """The fit of `config.r0_fit`, rendered as `config.render` renders."""
  fit = config.r0_fit
  return ColourFit(iters=int(fit.iters), supersample=int(fit.supersample),
                   interpolation=str(fit.interpolation), turn_deg=float(fit.turn_deg),
                   lr=float(fit.lr),
                   eps2d=float(config.render.eps2d), tile_size=int(config.render.tile_size),
                   background=tuple(float(b) for b in config.render.background),
                   capacity_margin=float(config.render.capacity_margin))


def _targets(image: np.ndarray, camera: camera_lib.Camera, settings: "ColourFit"):
  """[(camera, target image)]: I0 at its camera, then the supersampled camera (two, yawed
  by +-turn_deg, when it is > 0) with I0 warped to it by the rotation's homography (exact:
  the camera centre does not move) and `interpolation`, clipped to [0, 1]. Where a turned
  view looks past I0's edge the target repeats the edge (BORDER_REPLICATE): it keeps R0's
  edge Gaussians from fading into the background there (masking those pixels out
  instead measured 0.4 dB lower at yaw +-20)."""
  h, w = image.shape[:2]
  s = settings.supersample
  big = camera_lib.resize(camera, w * s, h * s)
  views = ([camera_lib.rotate_yaw(big, settings.turn_deg),
            camera_lib.rotate_yaw(big, -settings.turn_deg)] if settings.turn_deg > 0 else [big])
  out = [(camera, image)]
  for view in views:
    hom = reproject.rotation_homography(camera, view)
    warped = cv2.warpPerspective(image, hom, (w * s, h * s),
                                 flags=INTERPOLATIONS[settings.interpolation],
                                 borderMode=cv2.BORDER_REPLICATE)
    out.append((view, np.clip(warped, 0.0, 1.0)))
  return out


MEMO_SIZE = 2
_MEMO: collections.OrderedDict = collections.OrderedDict()  # digest -> (scene, losses)


def _digest(scene: gs.GaussianScene, camera: camera_lib.Camera, image: np.ndarray,
            settings: ColourFit) -> bytes:
  h = hashlib.blake2b(digest_size=20)
  h.update(repr((settings, scene.sh_degree, int(camera.width), int(camera.height))).encode())
  for leaf in (scene.means, scene.quats, scene.log_scales, scene.opacity_logits, scene.sh,
               scene.valid, camera.viewmat, camera.fx, camera.fy, camera.cx, camera.cy, image):
    a = np.ascontiguousarray(np.asarray(leaf))
    h.update(repr((a.dtype.str, a.shape)).encode())
    h.update(a.tobytes())
  return h.digest()


def fit_colours(scene: gs.GaussianScene, camera: camera_lib.Camera, image,
                settings: ColourFit, *, memo: bool = True) -> tuple[gs.GaussianScene, np.ndarray]:
  """The scene with its DC colours fitted (module docstring) and the loss before each
  step [iters]. `settings.iters` 0 returns the scene itself."""
  image = np.asarray(image, np.float32)
  if image.shape != (camera.height, camera.width, 3):
    raise ValueError(f"image {image.shape} does not match the {camera.width}x{camera.height} "
                     "camera")
  if settings.iters <= 0:
    return scene, np.zeros((0,), np.float32)
  key = _digest(scene, camera, image, settings) if memo else None
  if key in _MEMO:
    _MEMO.move_to_end(key)
    return _MEMO[key]
  result = _fit(scene, camera, image, settings)
  if key is not None:
    _MEMO[key] = result
    while len(_MEMO) > MEMO_SIZE:
      _MEMO.popitem(last=False)
  return result


def _fit(scene, camera, image, settings):
  if settings.interpolation not in INTERPOLATIONS:
    raise ValueError(f"interpolation {settings.interpolation!r} is not one of "
                     f"{sorted(INTERPOLATIONS)}")
  targets = _targets(image, camera, settings)
  means, quats, scales, opacities, _ = gs.activated(scene)
  caps = [rasterizer.plan_capacity(means, quats, scales, opacities, c.viewmat, c.K,
                                   width=c.width, height=c.height,
                                   tile_size=settings.tile_size, eps2d=settings.eps2d,
                                   margin=settings.capacity_margin)
          for c, _ in targets]
  step = _step(settings, tuple((c.width, c.height) for c, _ in targets), tuple(caps))
  optimiser = optax.adam(settings.lr)
  dc = scene.sh[:, :1]
  state = optimiser.init(dc)
  views = [(jnp.asarray(c.viewmat), jnp.asarray(c.K), jnp.asarray(t)) for c, t in targets]
  losses = []
  for _ in range(settings.iters):
    dc, state, loss = step(scene, dc, state, views)
    losses.append(loss)
  return (dataclasses.replace(scene, sh=scene.sh.at[:, :1].set(dc)),
          np.asarray(jax.device_get(losses), np.float32))


@functools.lru_cache(maxsize=8)
def _step(settings: ColourFit, sizes, caps):
  """One jitted Adam step on the DC coefficients, per settings, image sizes and capacities."""
  optimiser = optax.adam(settings.lr)
  background = jnp.asarray(settings.background, jnp.float32)

  def loss_fn(dc, scene, views):
    sh = scene.sh.at[:, :1].set(dc)
    means, quats, scales, opacities, _ = gs.activated(scene)
    total = 0.0
    for (w, h), cap, (viewmat, k, target) in zip(sizes, caps, views):
      out = rasterizer.rasterize(means, quats, scales, opacities, sh, viewmat, k,
                                 width=w, height=h, sh_degree=scene.sh_degree,
                                 background=background, tile_size=settings.tile_size,
                                 eps2d=settings.eps2d, tile_capacity=cap.tile_capacity,
                                 max_intersections=cap.max_intersections,
                                 max_visible=cap.max_visible)
      total = total + jnp.mean(jnp.square(out.rgb - target))
    return total

  @jax.jit
  def step(scene, dc, state, views):
    loss, grad = jax.value_and_grad(loss_fn)(dc, scene, views)
    updates, state = optimiser.update(grad, state, dc)
    return optax.apply_updates(dc, updates), state, loss

  return step
