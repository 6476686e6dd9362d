"""The host-stage interfaces: every backend is a callable of one of these shapes.

All backends take and return numpy arrays:
  image [H, W, 3] float32 in [0, 1]; mask [H, W] bool, True = pixel to INPAINT;
  depth [H, W] float32 camera z in metres.
Seeds are plain ints derived from the run's PRNG key, so runs are reproducible.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["Captioner", "Inpainter", "DepthEstimator"]


class Captioner(Protocol):

  def __call__(self, image: np.ndarray, *, image_name: str = "") -> str:
    ...


class Inpainter(Protocol):

  def __call__(self, image: np.ndarray, mask: np.ndarray, *, prompt: str, seed: int) -> np.ndarray:
    ...


class DepthEstimator(Protocol):
  """`rendered_depth` / `observed` are the current scene's render at this pose (or None)."""

  def __call__(self, image: np.ndarray, *, rendered_depth: np.ndarray | None = None,
               observed: np.ndarray | None = None) -> np.ndarray:
    ...

