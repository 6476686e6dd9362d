"""Colour conversions: sRGB <-> linear (IEC 61966-2-1) and HSV, float32 RGB triples/arrays."""

from __future__ import annotations

import numpy as np


def srgb_to_linear(c):
  c = np.asarray(c, np.float32)
  return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c):
  c = np.clip(c, 0.0, 1.0)
  return np.where(c <= 0.0031308, 12.92 * c,
                  1.055 * np.power(c, 1.0 / 2.4) - 0.055).astype(np.float32)


def hsv(h, s, v):
  """sRGB colour from hue in turns, saturation, value (scalars)."""
  h = (h % 1.0) * 6.0
  i = int(h) % 6
  f = h - int(h)
  p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
  return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
