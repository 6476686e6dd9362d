"""Texture building blocks: filtered patterns, noise and the hit context.

Colours are float32 RGB, sRGB-encoded or linear as each function says; arrays of M hits
are `[M]` (scalars per hit) or `[M,3]`. Patterns are box- or Gaussian-filtered by a
per-hit filter width `fw [M]` in metres (the footprint of one sample on the surface), so
fine detail fades instead of aliasing. Noise is a sum of the room's seeded sine waves.
"""

from __future__ import annotations

import numpy as np

from fd_jax.data.synthetic.room import P_FRONT, P_OFFSET, Room

TWO_PI = np.float32(2.0 * np.pi)

# ----------------------------------------------------------------------------------------
# Filtered patterns.


def smoothstep(e0, e1, x):
  t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
  return t * t * (3.0 - 2.0 * t)


def mix(a, b, t):
  """Colour blend: a, b [M,3] or [3]; t [M]."""
  return a + (b - a) * t[:, None]


def hash01(a, b=None, c=None, salt: int = 0):
  """Deterministic per-cell random number in [0, 1) from integer arrays."""
  h = np.asarray(a).astype(np.int64).astype(np.uint32) * np.uint32(0x9E3779B1)
  if b is not None:
    h ^= np.asarray(b).astype(np.int64).astype(np.uint32) * np.uint32(0x85EBCA77)
  if c is not None:
    h ^= np.asarray(c).astype(np.int64).astype(np.uint32) * np.uint32(0xC2B2AE3D)
  h ^= np.uint32((salt * 0x27D4EB2F) & 0xFFFFFFFF)
  h ^= h >> np.uint32(16)
  h *= np.uint32(0x7FEB352D)
  h ^= h >> np.uint32(15)
  h *= np.uint32(0x846CA68B)
  h ^= h >> np.uint32(16)
  return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _pulse_integral(x, h):
  """Antiderivative of the pulse train that is 1 within h of every integer."""
  f = x - np.floor(x)
  return np.floor(x) * (2.0 * h) + np.minimum(f, h) + np.maximum(f - (1.0 - h), 0.0)


def lines(x, h, w):
  """Box-filtered coverage in [0, 1] of lines of half-width h at integer x.

  Args:
    x: coordinate in units of the line period.
    h: line half-width in the same units.
    w: filter width in the same units (the sample footprint).
  """
  w = np.maximum(w, 1e-4)
  return np.clip((_pulse_integral(x + 0.5 * w, h) - _pulse_integral(x - 0.5 * w, h)) / w,
                 0.0, 1.0)


def atten(freq, fw):
  """Gaussian-filter attenuation of a sinusoid of `freq` cycles/m at footprint fw (m)."""
  return np.exp(-4.9 * (freq * fw) ** 2)


def cosine_palette(t, hue):
  """Colourful palette [M,3] (sRGB-ish, converted by the caller)."""
  ph = np.array([0.0, 0.33, 0.67], np.float32)
  return 0.5 + 0.5 * np.cos(TWO_PI * (t[:, None] + hue[:, None] + ph[None, :]))


# ----------------------------------------------------------------------------------------
# Hit context handed to the material functions.


class Hits:
  """Hits of one material: positions, face frame, local coordinates, parameters."""

  def __init__(self, room: Room, p, axis, nsign, surf, fw, lo, hi):
    self.room = room
    self.p = p                        # [M,3] world hit points.
    self.axis = axis                  # [M] normal axis 0/1/2.
    self.nsign = nsign                # [M] +-1: normal = nsign * e_axis.
    self.surf = surf                  # [M] surface index.
    self.fw = fw                      # [M] texture filter width (m).
    self.colors = room.surface_colors[surf]     # [M,4,3]
    self.params = room.surface_params[surf]     # [M,P]
    ua = np.array([2, 0, 0])[axis]
    va = np.array([1, 2, 1])[axis]
    m = np.arange(p.shape[0])
    self.lo, self.hi = lo, hi                   # [M,3] bounds of the surface's box.
    self.u = p[m, ua] - lo[m, ua]               # [M] horizontal-ish local coordinate.
    self.v = p[m, va] - lo[m, va]               # [M] vertical (down) / depth coordinate.
    self.su = hi[m, ua] - lo[m, ua]             # [M] extent along u.
    self.sv = hi[m, va] - lo[m, va]             # [M] extent along v.

  def __len__(self):
    return self.p.shape[0]

  def sub(self, idx) -> "Hits":
    c = object.__new__(Hits)
    for k, val in self.__dict__.items():
      c.__dict__[k] = val if k == "room" else val[idx]
    return c

  def col(self, i):
    return self.colors[:, i]

  def par(self, i):
    return self.params[:, i]

  def q(self, scale=1.0):
    """Noise coordinates: world point plus the surface's offset."""
    return (self.p + self.params[:, P_OFFSET:P_OFFSET + 3]) * np.float32(scale)

  def front(self):
    """Mask of hits on the surface's front face (axis == params[P_FRONT])."""
    return self.axis == self.params[:, P_FRONT].astype(np.int64)


def fbm(room: Room, q, tag: int, fw=None, scale: float = 1.0, octaves: int | None = None):
  """Sum-of-sines fractal noise, roughly in [-1, 1].

  Args:
    room: supplies the seeded wave vectors.
    q: [M,3] coordinates (metres, already scaled by the caller if desired).
    tag: which phase set to use (decorrelates different uses).
    fw: optional [M] filter width in the units of q / scale; high octaves are
      attenuated when they would alias.
    scale: frequency multiplier.
    octaves: use only the lowest this many waves (smoother noise).
  """
  k = room.noise_vecs.shape[0] if octaves is None else int(octaves)
  vecs = room.noise_vecs[:k] * np.float32(scale)
  arg = q.astype(np.float32) @ vecs.T + room.noise_phase[tag, :k]
  s = np.sin(arg)
  if fw is not None:
    freq = np.linalg.norm(vecs, axis=1) / TWO_PI
    s *= atten(freq[None, :], fw[:, None])
  amp = room.noise_amp[:k]
  return (s @ (amp / amp.sum() * room.noise_amp.sum())).astype(np.float32)

