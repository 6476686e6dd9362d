"""Backends that need nothing beyond the core: captions from the config or a JSON
mapping, OpenCV inpainting, constant / file / rendered depth (see `protocols`)."""

from __future__ import annotations

import json
import logging
import os

import cv2
import numpy as np

from fd_jax.data import readers
from fd_jax.data import writers
from fd_jax.errors import UserError

__all__ = ["StaticCaptioner", "MappingCaptioner", "OpenCVInpainter", "inpaint_arguments",
           "complete_depth", "RenderedDepth", "ConstantDepth", "FileDepth"]




class StaticCaptioner:
  """The prompt from the config, whatever the image."""

  def __init__(self, prompt: str):
    self.prompt = prompt

  def __call__(self, image, *, image_name=""):
    del image, image_name
    return self.prompt


class MappingCaptioner:
  """Captions from a JSON file {image file name: caption} (the Replica-20 layout)."""

  def __init__(self, mapping_file: str):
    if not mapping_file:
      raise UserError("caption.backend=mapping needs --config.caption.mapping_file=FILE.json")
    try:
      with open(mapping_file, encoding="utf-8") as f:
        self.mapping = json.load(f)
    except FileNotFoundError:
      raise UserError(f"caption mapping file not found: {mapping_file}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise UserError(f"caption mapping file {mapping_file} is not valid JSON: {e}") from None
    if not isinstance(self.mapping, dict):
      raise UserError(f"caption mapping file {mapping_file} must hold a JSON object")

  def __call__(self, image, *, image_name=""):
    del image
    key = os.path.basename(image_name)
    if key not in self.mapping:
      raise UserError(f"no caption for {key!r} in the mapping file "
                      f"({len(self.mapping)} entries)")
    return str(self.mapping[key])


# --- inpainters -----------------------------------------------------------------------


def inpaint_arguments(image, mask) -> tuple[np.ndarray, np.ndarray]:
  """(image float32 [H, W, 3], mask bool [H, W]) checked; a ValueError names the shapes."""
  image = np.asarray(image, np.float32)
  mask = np.asarray(mask, bool)
  if image.ndim != 3 or image.shape[2] != 3 or mask.shape != image.shape[:2]:
    raise ValueError(f"need image [H, W, 3] and mask [H, W], got {image.shape}, {mask.shape}")
  return image, mask


class OpenCVInpainter:
  """cv2.inpaint (Telea's fast marching or Navier-Stokes); prompt and seed unused.

  Observed pixels are returned unchanged.
  """

  def __init__(self, method: str, radius: int):
    self.flag = {"telea": cv2.INPAINT_TELEA, "ns": cv2.INPAINT_NS}[method]
    self.radius = int(radius)

  def __call__(self, image, mask, *, prompt="", seed=0):
    del prompt, seed
    image, mask = inpaint_arguments(image, mask)
    if not mask.any():
      return image.copy()
    if mask.all():  # Nothing to propagate from: a neutral grey.
      return np.full(image.shape, 0.5, np.float32)
    out = cv2.inpaint(writers.to_uint8(image), mask.astype(np.uint8) * 255, self.radius, self.flag)
    out = out.astype(np.float32) / 255.0
    return np.where(mask[..., None], out, image).astype(np.float32)


# --- depth ----------------------------------------------------------------------------


def complete_depth(depth: np.ndarray, known: np.ndarray) -> np.ndarray:
  """Fills unknown pixels by propagation from the known border (inverse-depth inpaint).

  Inverse depth is interpolated (planes stay closer to planar under perspective) with
  OpenCV's Navier-Stokes inpainting on float32 (no 8-bit quantisation). Not Telea:
  its fast-marching update adds a term of unit scale whatever the data range, so on
  an encoding in [0, 1] it fills noise (errors of 50-95 % on a tilted plane vs 4-8 %).
  """
  known = known & np.isfinite(depth) & (depth > 0)
  if known.all():
    return depth.astype(np.float32)
  if not known.any():
    raise ValueError("cannot complete a depth map with no known pixel")
  inv = np.where(known, 1.0 / np.where(known, depth, 1.0), 0.0)
  lo, hi = inv[known].min(), inv[known].max()
  span = max(hi - lo, 1e-6)
  enc = np.where(known, (inv - lo) / span, 0.0).astype(np.float32)
  filled = cv2.inpaint(enc, (~known).astype(np.uint8) * 255, 5, cv2.INPAINT_NS)
  inv_filled = np.where(known, inv, lo + np.clip(filled, 0.0, 1.0) * span)
  return (1.0 / np.maximum(inv_filled, 1e-6)).astype(np.float32)


class RenderedDepth:
  """New-view depth = the scene's rendered depth, completed into the holes."""

  def __call__(self, image, *, rendered_depth=None, observed=None):
    if rendered_depth is None or observed is None:
      raise UserError("depth.backend=rendered needs a scene render; use it for new views")
    del image
    observed = np.asarray(observed, bool)
    if not observed.any():
      raise UserError("the scene renders nothing at this pose, so there is no depth to "
                      "complete (depth.backend=rendered); check the predictor's output or "
                      "use depth.backend=constant")
    return complete_depth(np.asarray(rendered_depth, np.float32), observed)


class ConstantDepth:
  """A fronto-parallel plane at a fixed distance (geometry right only for pure rotations)."""

  def __init__(self, value: float):
    if not value > 0:
      raise UserError(f"depth.constant must be > 0 metres, got {value}")
    self.value = float(value)
    logging.warning("depth backend 'constant': every pixel at %.2f m; the geometry is only "
                    "right for pure camera rotations", self.value)

  def __call__(self, image, *, rendered_depth=None, observed=None):
    del rendered_depth, observed
    return np.full(np.asarray(image).shape[:2], self.value, np.float32)


class FileDepth:
  """Depth read from a file (.npy metres, or 16-bit PNG scaled by `png_scale`)."""

  def __init__(self, path: str, png_scale: float):
    if not path:
      raise UserError("depth.backend=file needs --config.input.depth=FILE")
    self.depth = readers.load_depth(path, png_scale=png_scale)

  def __call__(self, image, *, rendered_depth=None, observed=None):
    del rendered_depth, observed
    if self.depth.shape != np.asarray(image).shape[:2]:
      raise UserError(f"depth file of shape {self.depth.shape} does not match the image "
                      f"{np.asarray(image).shape[:2]}")
    return self.depth
