"""`Renderer`: the rasterizer with host-side capacity planning and a compiled-function cache.

Every stage that renders (observe, fit, outputs, evaluation) shares one `Renderer`, so each
(image size, capacity) compiles once per process. Capacities are planned on the host from
the scene (`fd_jax.plan_capacity`), bucketed up by `render.capacity_margin`, and per image
size they only grow, so repeated calls reuse the compiled code.
"""

from __future__ import annotations

import weakref

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax.completion import optimise
from fd_jax.splatting import gaussians as gs
from fd_jax.splatting import rasterizer

__all__ = ["Renderer"]


class Renderer:
  """`renderer(scene, camera)` -> the rasterizer output as numpy (rgb [H, W, 3], alpha
  [H, W], depth [H, W] expected depth / alpha); see `fd_jax.splatting.rasterizer`.

  `remember=True` (the evaluation's): a render of a scene object still alive at a camera
  it was rendered at before is returned again instead of rendered (its arrays read-only),
  so a pipeline's renders at the evaluation views (R0's coverage, the final views) serve
  the scoring too. Entries go with their scene (weak references): only live scenes' renders
  are held, and `forget()` drops them all.
  """

  def __init__(self, config, *, remember: bool = False):
    self.tile_size = int(config.render.tile_size)
    self.eps2d = float(config.render.eps2d)
    self.margin = float(config.render.capacity_margin)
    self.background = tuple(float(b) for b in config.render.background)
    self._jitted = {}
    self._steps = {}
    self._caps = {}  # (width, height, window) -> Capacity
    # (id(scene), camera values) -> (weak reference to the scene, output); None: off.
    self._memo = {} if remember else None
    self.memo_hits = 0

  def capacity(self, scene, cameras, window=None) -> rasterizer.Capacity:
    """A capacity that holds `scene` at every camera of `cameras` (all of one size), or,
    with `window` = (w, h), in every tile-aligned w x h window of those frames."""
    means, quats, scales, opacities, _ = gs.activated(scene)
    caps = [rasterizer.plan_capacity(means, quats, scales, opacities, c.viewmat, c.K,
                                     width=c.width, height=c.height, tile_size=self.tile_size,
                                     eps2d=self.eps2d, window=window)
            for c in cameras]
    need = rasterizer.Capacity(*(max(c[i] for c in caps) for i in range(3)))
    key = (cameras[0].width, cameras[0].height, window)
    cap = self._caps.get(key, rasterizer.Capacity(0, 0, 0))
    if any(n > c for n, c in zip(need, cap)):
      cap = rasterizer.Capacity(*(max(c, int(n * self.margin)) for n, c in zip(need, cap)))
      self._caps[key] = cap
    return cap

  def planned(self, width: int, height: int, window=None) -> rasterizer.Capacity | None:
    """The capacity `capacity` last planned for this image size (and window), or None:
    what a caller renders with first, planning again only when it overflows."""
    return self._caps.get((width, height, window))

  def render_kwargs(self, cap: rasterizer.Capacity) -> dict:
    """The static keyword arguments of `fd_jax.render` at capacity `cap`."""
    return dict(background=jnp.asarray(self.background, jnp.float32),
                tile_size=self.tile_size, eps2d=self.eps2d,
                tile_capacity=cap.tile_capacity, max_intersections=cap.max_intersections,
                max_visible=cap.max_visible)

  def compiled(self, name: str, key, make):
    """A cache of compiled functions: `make()` is called once per (name, key)."""
    if (name, key) not in self._jitted:
      self._jitted[(name, key)] = make()
    return self._jitted[(name, key)]

  def optimise_step(self, settings: optimise.OptimiseSettings, K):
    """(optimiser, jitted step) of `optimise.make_optimise_step`, one per settings."""
    if settings not in self._steps:
      self._steps[settings] = optimise.make_optimise_step(settings, K)
    return self._steps[settings]

  def __call__(self, scene, cam):
    """Renders at this image size's current capacity; only when something overflows
    it (or there is none yet) is the capacity planned, grown and the view rendered
    again. Planning every call cost ~0.2 s at 1.6 M Gaussians, ~10 % of a render."""
    if self._memo is None:
      return self._planned_render(scene, cam)
    for k in [k for k, (ref, _) in self._memo.items() if ref() is None]:
      del self._memo[k]  # their scenes are gone
    key = (id(scene), _camera_key(cam))
    hit = self._memo.get(key)
    if hit is not None and hit[0]() is scene:
      self.memo_hits += 1
      return hit[1]
    out = self._planned_render(scene, cam)
    for a in jax.tree_util.tree_leaves(out):
      a.flags.writeable = False  # shared by every caller of this render
    self._memo[key] = (weakref.ref(scene), out)
    return out

  def forget(self) -> None:
    """Drops every remembered render (`remember=True`)."""
    if self._memo is not None:
      self._memo.clear()

  def _planned_render(self, scene, cam):
    cap = self.planned(cam.width, cam.height)
    if cap is not None:
      out = self._render(scene, cam, cap)
      if int(out.overflow) == 0:
        return out
    return self._render(scene, cam, self.capacity(scene, [cam]))

  def _render(self, scene, cam, cap):
    fn = self.compiled("render", (cam.width, cam.height, cap), lambda: jax.jit(
        lambda s, c: rasterizer.render(s, c, **self.render_kwargs(cap))))
    return jax.tree_util.tree_map(np.asarray, fn(scene, cam))


def _camera_key(cam) -> tuple:
  """A camera's exact values (intrinsics, world-to-camera, size) as a hashable key."""
  values = np.concatenate([np.ravel(np.asarray(x, np.float64))
                           for x in (cam.fx, cam.fy, cam.cx, cam.cy, cam.viewmat)])
  return (cam.width, cam.height, values.tobytes())
