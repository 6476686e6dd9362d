"""The `transformers_depth` backend: monocular depth from a local depth-estimation model.

  image [H, W, 3] float32 in [0, 1] -> depth [H, W] float32 camera z in metres (> 0).
  rendered_depth [H, W] metres and observed [H, W] bool: the scene at this pose (new
  views), or None (the input view I0).

The folder holds a model that `AutoModelForDepthEstimation` and `AutoImageProcessor`
load (e.g. Depth Anything V2 metric indoor, DPT). The network's output at its own
resolution is resized bilinearly to H x W. `depth.mode`:
  metric   the output is metres (Depth Anything metric heads, ZoeDepth). Returned as is;
           the pipeline's alignment step (`depth.align`) then fits its scale to the scene.
  relative the output is an affine-invariant INVERSE depth (disparity), as MiDaS, DPT
           and relative Depth Anything produce: disparity d ~ a / z + b with unknown a, b.
           With a render, 1 / rendered_depth ~ s * d + t is fitted on the observed pixels
           by the pipeline's robust fit (fd_jax.completion.align.fit_scale_shift, Cauchy IRLS,
           `depth.align_iters`), and z = 1 / (s * d + t), with inverse depths below
           1 / (`relative_max_factor` * the farthest rendered depth) clamped there. Without
           a render (I0) or with under 16 usable observed pixels, z = k / d with k set so
           that the median depth is `relative_median_m`.
  auto     metric if the model's config says so (`depth_estimation_type: metric`, as
           Depth Anything configs do), else relative.
torch and transformers are imported on first use (the [depth] extra).
"""

from __future__ import annotations

import logging

import jax.numpy as jnp
import numpy as np

from fd_jax.backends import torch_device
from fd_jax.completion import align
from fd_jax.errors import UserError

__all__ = ["MODES", "disparity_to_depth", "median_scaled_depth", "LearnedDepth", "make_depth"]

MODES = ("auto", "metric", "relative")
_MIN_DEPTH = 1e-3  # metres; the predictor needs positive depth everywhere


def median_scaled_depth(disparity: np.ndarray, median_m: float) -> np.ndarray:
  """z = k / d with k chosen so that median(z) over valid pixels is `median_m` metres."""
  d = np.asarray(disparity, np.float64)
  valid = np.isfinite(d) & (d > 0)
  if not valid.any():
    raise RuntimeError("the depth model predicted no positive disparity")
  floor = np.percentile(d[valid], 1) * 0.5  # zeros / the sky: clamp to far, not infinite
  d = np.where(valid, np.maximum(d, floor), floor)
  z = 1.0 / d
  z *= float(median_m) / np.median(z)
  return np.maximum(z, _MIN_DEPTH).astype(np.float32)


def disparity_to_depth(disparity, rendered_depth, observed, *, iters: int,
                       median_m: float, max_factor: float):
  """Metric depth from relative disparity aligned to `rendered_depth` on `observed`.

  Returns (depth [H, W] float32, (s, t)); see the module docstring. Falls back to
  `median_scaled_depth` (and s = t = nan) with fewer than 16 usable pixels.
  """
  d = np.asarray(disparity, np.float32)
  z_r = np.asarray(rendered_depth, np.float32)
  m = np.asarray(observed, bool) & np.isfinite(z_r) & (z_r > 0) & np.isfinite(d) & (d > 0)
  if m.sum() < 16:
    logging.warning("relative depth: %d observed pixels to align to; scaling to a median "
                    "of %.2f m instead", int(m.sum()), median_m)
    return median_scaled_depth(d, median_m), (float("nan"), float("nan"))
  target = np.where(m, 1.0 / np.where(m, z_r, 1.0), 0.0).astype(np.float32)
  s, t = align.fit_scale_shift(jnp.asarray(d), jnp.asarray(target), jnp.asarray(m),
                               fit_shift=True, iters=int(iters))
  s, t = float(s), float(t)
  inv = s * d.astype(np.float64) + t
  min_inv = 1.0 / (float(max_factor) * float(z_r[m].max()))
  z = 1.0 / np.maximum(np.where(np.isfinite(inv), inv, min_inv), min_inv)
  return np.maximum(z, _MIN_DEPTH).astype(np.float32), (s, t)


class LearnedDepth:
  """A transformers depth-estimation model behind the `DepthEstimator` protocol."""

  def __init__(self, *, model_path: str, mode: str, dtype: str, device: str,
               align_iters: int, relative_median_m: float, relative_max_factor: float):
    if mode not in MODES:
      raise UserError(f"unknown depth.mode {mode!r}; use {', '.join(MODES)}")
    if not float(relative_median_m) > 0 or not float(relative_max_factor) >= 1:
      raise UserError("depth.relative_median_m must be > 0 and depth.relative_max_factor "
                      ">= 1")
    self.device = torch_device.resolve_device(device, what="depth")
    self.dtype = torch_device.resolve_dtype(dtype, self.device, what="depth")
    path = torch_device.check_model_dir(
        model_path, what="depth.model_path",
        example="depth-anything/Depth-Anything-V2-Metric-Indoor-Large-hf")
    self.path = path
    self.processor, self.model = _load(path, self.dtype, self.device)
    if mode == "auto":
      kind = getattr(self.model.config, "depth_estimation_type", None)
      mode = "metric" if kind == "metric" else "relative"
    self.mode = mode
    self.align_iters = int(align_iters)
    self.median_m = float(relative_median_m)
    self.max_factor = float(relative_max_factor)
    logging.info("depth: %s from %s (%s output) on %s", type(self.model).__name__, path,
                 mode, self.device)

  def predict(self, image) -> np.ndarray:
    """The raw network output resized to the image: [H, W] float32 (metres or disparity)."""
    import torch  # pylint: disable=g-import-not-at-top
    image = np.asarray(image, np.float32)
    h, w = image.shape[:2]
    u8 = (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    inputs = self.processor(images=u8, return_tensors="pt")
    pixels = inputs["pixel_values"].to(self.device, self.dtype)
    with torch.inference_mode():
      out = self.model(pixel_values=pixels).predicted_depth
      if out.ndim == 3:
        out = out[:, None]
      out = torch.nn.functional.interpolate(out.float(), size=(h, w), mode="bilinear",
                                            align_corners=False)
    return out[0, 0].cpu().numpy().astype(np.float32)

  def __call__(self, image, *, rendered_depth=None, observed=None):
    raw = self.predict(image)
    if not np.isfinite(raw).all():
      raise RuntimeError(f"the depth model in {self.path} returned NaN/inf (dtype "
                         f"{self.dtype}); try --config.depth.dtype=float32")
    if self.mode == "metric":
      return np.maximum(raw, _MIN_DEPTH).astype(np.float32)
    if rendered_depth is None or observed is None:
      return median_scaled_depth(raw, self.median_m)
    depth, (s, t) = disparity_to_depth(raw, rendered_depth, observed, iters=self.align_iters,
                                       median_m=self.median_m, max_factor=self.max_factor)
    logging.info("relative depth aligned in inverse depth: s %.4g t %+.4g", s, t)
    return depth


def _load(path, dtype, device):
  from transformers import (
    AutoImageProcessor,  # pylint: disable=g-import-not-at-top
    AutoModelForDepthEstimation,  # pylint: disable=g-import-not-at-top
  )
  processor, model = torch_device.load_pretrained(
      path, what="a depth-estimation model", processor_cls=AutoImageProcessor,
      model_cls=AutoModelForDepthEstimation, dtype=dtype)
  return processor, model.to(device).eval()


def make_depth(config) -> LearnedDepth:
  """The `transformers_depth` backend from `config.depth`."""
  d = config.depth
  return LearnedDepth(model_path=d.model_path, mode=d.mode, dtype=d.dtype, device=d.device,
                      align_iters=d.align_iters, relative_median_m=d.relative_median_m,
                      relative_max_factor=d.relative_max_factor)
