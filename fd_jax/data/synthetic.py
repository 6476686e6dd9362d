"""Procedural indoor room rendered by analytic ray casting (the embedded demo scene).

The scene is independent of any splatting code: a closed box room with axis-aligned
furniture, rendered by exact ray / box intersection with procedural textures and
analytic Lambertian lighting, so an image and its exact depth exist for any pose.

Units and conventions (shared with `fd_jax.render.camera`):
  * World coordinates in metres with OpenCV-like axes: x right, y DOWN, z forward. The
    floor is the plane y = 0, the ceiling y = -room height, the front wall z = 0 (behind
    the default camera) and the back wall z = room depth; side walls at x = -+width / 2.
  * Cameras: `viewmat [4,4]` world-to-camera, intrinsics in pixels, pixel (u, v) centred at
    (u + 0.5, v + 0.5). Any object with `fx, fy, cx, cy, viewmat, width, height`
    (e.g. `fd_jax.render.camera.Camera`) is accepted; fields are read with `np.asarray`.
  * `render_view` returns `rgb [H,W,3] float32` in [0, 1] (sRGB-encoded display values;
    the supersamples are blurred by a Gaussian camera PSF and averaged in LINEAR colour
    before encoding) and
    `depth [H,W] float32`: camera-space z in metres (not ray length) of the first surface
    hit by the ray through the pixel centre. The room is closed, so every pixel hits.

A `Room` is a frozen dataclass of numpy arrays: K boxes `box_min / box_max [K,3]`, per
surface (6 room faces, then the K boxes) material ids, linear-RGB colours and texture
parameters, L point lights and the seeded noise waves used by the textures. Everything is
a pure function of the seed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import cv2
import numpy as np

from fd_jax.render import camera as camera_lib

__all__ = [
    "Room",
    "make_room",
    "describe",
    "default_camera",
    "look_camera",
    "render_view",
    "render_yaw_views",
    "DEFAULT_CAMERA_POSITION",
    "DEFAULT_CAMERA_PITCH_DEG",
]

# Default input view: near the front wall, 2.1 m above the floor, pitched 10 degrees down.
DEFAULT_CAMERA_POSITION = (0.0, -2.1, 0.5)
DEFAULT_CAMERA_PITCH_DEG = 10.0

# Surface indices: room faces 0..5 = left (x min), right (x max), ceiling (y min),
# floor (y max), front (z min), back (z max), i.e. 2 * axis + (max side); box k is 6 + k.
_NUM_ROOM_FACES = 6

# Material ids.
(_PLASTER, _WALLPAPER, _FLOOR_WOOD, _TILES, _CEIL_TILES, _FABRIC, _WOOD, _PAINT,
 _PICTURE, _LIGHT_PANEL, _WINDOW, _BOOKS, _METAL, _RUG, _CHECKER, _LAMPSHADE) = range(16)
_EMISSIVE = (_LIGHT_PANEL, _WINDOW, _LAMPSHADE)

# Texture parameter slots (surface_params[:, i]); unused slots are 0.
_P_OFFSET = 0       # 0..2: 3-D offset decorrelating noise between surfaces.
_P_STYLE = 3        # material-specific style switch.
_P_FRONT = 4        # axis (0, 1, 2) of the face that shows the "front" texture.
_P_A, _P_B, _P_C, _P_D, _P_E, _P_F = range(5, 11)   # free per-material numbers.
_P_FLIP = 11        # 1: mirror u on the front face (pictures seen from -x etc.).
_NUM_PARAMS = 12

_NUM_NOISE_TAGS = 8
_TWO_PI = np.float32(2.0 * np.pi)
_EPS = 1e-4


@dataclasses.dataclass(frozen=True, eq=False)
class Room:
  """A procedural room; all arrays are numpy, see the module docstring for axes.

  Attributes:
    seed: the seed it was made from.
    bounds_min, bounds_max: [3] interior of the room (metres).
    box_min, box_max: [K, 3] axis-aligned boxes (furniture, frames, lights, ...).
    box_names: K short names ("table_top", "picture", ...), for debugging and tests.
    box_casts_shadow: [K] bool, False for light housings (lamp shade, ceiling panel).
    surface_material: [6 + K] int material id (room faces first: left, right,
      ceiling, floor, front, back).
    surface_colors: [6 + K, 4, 3] float32 linear-RGB palette of each surface.
    surface_params: [6 + K, 12] float32 texture parameters.
    light_pos: [L, 3] point-light positions; light_rgb: [L, 3] intensities (W-ish/sr).
    light_casts_shadow: [L] bool.
    ambient: [3] linear ambient irradiance.
    exposure: scalar multiplier applied to linear radiance before clipping.
    noise_vecs: [Kn, 3] float32 wave vectors (2*pi*frequency*direction, rad/m).
    noise_amp: [Kn] float32 amplitudes; noise_phase: [tags, Kn] float32 phases.
  """

  seed: int
  bounds_min: np.ndarray
  bounds_max: np.ndarray
  box_min: np.ndarray
  box_max: np.ndarray
  box_names: tuple
  box_casts_shadow: np.ndarray
  surface_material: np.ndarray
  surface_colors: np.ndarray
  surface_params: np.ndarray
  light_pos: np.ndarray
  light_rgb: np.ndarray
  light_casts_shadow: np.ndarray
  ambient: np.ndarray
  exposure: float
  noise_vecs: np.ndarray
  noise_amp: np.ndarray
  noise_phase: np.ndarray

  @property
  def size(self) -> np.ndarray:
    """Interior (width, height, depth) in metres."""
    return self.bounds_max - self.bounds_min

  @property
  def num_boxes(self) -> int:
    return int(self.box_min.shape[0])


# ----------------------------------------------------------------------------------------
# Small numeric helpers.


def _srgb_to_linear(c):
  c = np.asarray(c, np.float32)
  return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _linear_to_srgb(c):
  c = np.clip(c, 0.0, 1.0)
  return np.where(c <= 0.0031308, 12.92 * c,
                  1.055 * np.power(c, 1.0 / 2.4) - 0.055).astype(np.float32)


def _hsv(h, s, v):
  """sRGB colour from hue in turns, saturation, value (scalars)."""
  h = (h % 1.0) * 6.0
  i = int(h) % 6
  f = h - int(h)
  p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
  return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def _smoothstep(e0, e1, x):
  t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
  return t * t * (3.0 - 2.0 * t)


def _mix(a, b, t):
  """Colour blend: a, b [M,3] or [3]; t [M]."""
  return a + (b - a) * t[:, None]


def _hash01(a, b=None, c=None, salt: int = 0):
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


def _lines(x, h, w):
  """Box-filtered coverage in [0, 1] of lines of half-width h at integer x.

  Args:
    x: coordinate in units of the line period.
    h: line half-width in the same units.
    w: filter width in the same units (the sample footprint).
  """
  w = np.maximum(w, 1e-4)
  return np.clip((_pulse_integral(x + 0.5 * w, h) - _pulse_integral(x - 0.5 * w, h)) / w,
                 0.0, 1.0)


def _atten(freq, fw):
  """Gaussian-filter attenuation of a sinusoid of `freq` cycles/m at footprint fw (m)."""
  return np.exp(-4.9 * (freq * fw) ** 2)


# ----------------------------------------------------------------------------------------
# Hit context handed to the material functions.


class _Ctx:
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

  def sub(self, idx) -> "_Ctx":
    c = object.__new__(_Ctx)
    for k, val in self.__dict__.items():
      c.__dict__[k] = val if k == "room" else val[idx]
    return c

  def col(self, i):
    return self.colors[:, i]

  def par(self, i):
    return self.params[:, i]

  def q(self, scale=1.0):
    """Noise coordinates: world point plus the surface's offset."""
    return (self.p + self.params[:, _P_OFFSET:_P_OFFSET + 3]) * np.float32(scale)

  def front(self):
    """Mask of hits on the surface's front face (axis == params[_P_FRONT])."""
    return self.axis == self.params[:, _P_FRONT].astype(np.int64)


def _fbm(room: Room, q, tag: int, fw=None, scale: float = 1.0, octaves: int | None = None):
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
    freq = np.linalg.norm(vecs, axis=1) / _TWO_PI
    s *= _atten(freq[None, :], fw[:, None])
  amp = room.noise_amp[:k]
  return (s @ (amp / amp.sum() * room.noise_amp.sum())).astype(np.float32)


# ----------------------------------------------------------------------------------------
# Materials. Each returns (albedo [M,3], emission [M,3] or None), linear RGB.


def _wood_grain(ctx: _Ctx, along, r1, r2, ring_freq, light, dark, tag=0):
  """Solid wood: growth rings around a log axis parallel to `along`.

  r1, r2 are the coordinates across the grain relative to the log centre (metres).
  """
  q = np.stack([along * 0.6, r1 * 3.0, r2 * 3.0], 1)
  warp = _fbm(ctx.room, q, tag)
  rho = np.sqrt(r1 * r1 + r2 * r2) * ring_freq + 1.2 * warp + 0.25 * np.sin(along * 3.1)
  a1 = _atten(ring_freq, ctx.fw)
  a2 = _atten(2.0 * ring_freq, ctx.fw)
  g = 0.5 + 0.32 * np.cos(_TWO_PI * rho) * a1 + 0.18 * np.cos(2 * _TWO_PI * rho) * a2
  fibre_f = 160.0
  fib = 1.0 + 0.07 * np.sin(_TWO_PI * (r1 * fibre_f + r2 * 37.0 + 3.0 * warp)) * \
      _atten(fibre_f, ctx.fw)
  return _mix(light, dark, np.clip(g, 0, 1)) * fib[:, None]


def _mat_plaster(ctx: _Ctx):
  n = _fbm(ctx.room, ctx.q(), 1, ctx.fw, scale=1.0)
  return ctx.col(0) * (1.0 + 0.09 * n)[:, None], None


def _mat_wallpaper(ctx: _Ctx):
  period = np.maximum(ctx.par(_P_A), 0.05)
  w = ctx.fw / period
  x = ctx.u / period
  stripe = _lines(x, 0.22, w)
  base = _mix(ctx.col(0), ctx.col(1), stripe)
  # Small diamonds between the stripes, offset every other row.
  p2 = 0.5 * period
  row = np.floor(ctx.v / p2)
  fu = (ctx.u / p2 + 0.5 * (row % 2) + 0.5) % 1.0 - 0.5
  fv = (ctx.v / p2) % 1.0 - 0.5
  d = np.abs(fu) + np.abs(fv)
  ww = ctx.fw / p2
  diamond = 1.0 - _smoothstep(0.16 - ww, 0.16 + ww, d)
  diamond *= 1.0 - stripe
  base = _mix(base, ctx.col(2), 0.8 * diamond)
  n = _fbm(ctx.room, ctx.q(), 2, ctx.fw, scale=2.0)
  return base * (1.0 + 0.05 * n)[:, None], None


def _tile_albedo(ctx: _Ctx, u, v, period, grout, c_tile, c_alt, c_grout, salt):
  iu = np.floor(u / period)
  iv = np.floor(v / period)
  r = _hash01(iu, iv, None, salt)
  checker = ((iu + iv) % 2).astype(np.float32)
  tile = _mix(c_tile, c_alt, checker) * (0.88 + 0.24 * r)[:, None]
  glaze = _fbm(ctx.room, ctx.q(), 3, ctx.fw, scale=3.0)
  tile = tile * (1.0 + 0.05 * glaze)[:, None]
  h = 0.5 * grout / period
  w = ctx.fw / period
  gu, gv = _lines(u / period, h, w), _lines(v / period, h, w)
  g = 1.0 - (1.0 - gu) * (1.0 - gv)
  return _mix(tile, c_grout, g)


def _mat_tiles(ctx: _Ctx):
  period = np.maximum(ctx.par(_P_A), 0.05)
  grout = ctx.par(_P_B)
  return _tile_albedo(ctx, ctx.u, ctx.v, period, grout, ctx.col(0), ctx.col(1),
                      ctx.col(2), 11), None


def _mat_ceil_tiles(ctx: _Ctx):
  period = np.maximum(ctx.par(_P_A), 0.1)
  h = 0.5 * 0.022 / period
  w = ctx.fw / period
  g = 1.0 - (1.0 - _lines(ctx.u / period, h, w)) * (1.0 - _lines(ctx.v / period, h, w))
  speck = _fbm(ctx.room, ctx.q(), 4, ctx.fw, scale=6.0)
  tile = ctx.col(0) * (1.0 + 0.12 * speck)[:, None]
  return _mix(tile, ctx.col(1), g), None


def _weave(ctx: _Ctx, u, v, period):
  """Plain-weave thread pattern, attenuated below the sampling resolution."""
  f = 1.0 / period
  a = _atten(f, ctx.fw)
  su = np.sin(_TWO_PI * u * f)
  sv = np.sin(_TWO_PI * v * f)
  return 1.0 + 0.18 * su * sv * a * a + 0.06 * (su + sv) * a


def _mat_fabric(ctx: _Ctx):
  base = ctx.col(0)
  # Plaid of two thin colour bands, 6-10 cm period.
  period = np.maximum(ctx.par(_P_A), 0.03)
  w = ctx.fw / period
  band = 0.5 * (_lines(ctx.u / period, 0.12, w) + _lines(ctx.v / period, 0.12, w))
  col = _mix(base, ctx.col(1), 0.55 * band)
  # Cushion seams (dark stitched lines) every _P_B metres along u.
  seam = ctx.par(_P_B)
  has = seam > 0
  sl = np.where(has, _lines(ctx.u / np.maximum(seam, 0.1), 0.008 / np.maximum(seam, 0.1),
                            ctx.fw / np.maximum(seam, 0.1)), 0.0)
  col = col * (1.0 - 0.5 * sl)[:, None]
  n = _fbm(ctx.room, ctx.q(), 5, ctx.fw, scale=2.0)
  return col * (_weave(ctx, ctx.u, ctx.v, 0.004) * (1.0 + 0.06 * n))[:, None], None


def _mat_floor_wood(ctx: _Ctx):
  """Floor boards running along z with staggered ends, gaps and per-board colour."""
  width = np.maximum(ctx.par(_P_A), 0.08)
  length = np.maximum(ctx.par(_P_B), 0.5)
  x, z = ctx.p[:, 0] - ctx.lo[:, 0], ctx.p[:, 2]
  i = np.floor(x / width)
  off = _hash01(i, None, None, 21) * length
  zz = z + off
  j = np.floor(zz / length)
  a = x - i * width
  b = zz - j * length
  r = _hash01(i, j, None, 22)
  r2 = _hash01(i, j, None, 23)
  # Log centre somewhere below / beside the board so rings show as arcs and stripes.
  c1 = (r2 - 0.5) * 0.3 + 0.5 * width
  depth = 0.05 + 0.3 * _hash01(i, j, None, 24)
  grain = _wood_grain(ctx, b + 7.0 * r, a - c1, depth, ctx.par(_P_C),
                      ctx.col(0), ctx.col(1), tag=0)
  tint = _mix(np.ones_like(grain), ctx.col(2) / np.maximum(ctx.col(0), 1e-3), 0.5 * r2)
  col = grain * (0.75 + 0.45 * r)[:, None] * np.clip(tint, 0.6, 1.6)
  gap_a = _lines(x / width, 0.0025 / width, ctx.fw / width)
  gap_b = _lines(zz / length, 0.002 / length, ctx.fw / length)
  gap = 1.0 - (1.0 - gap_a) * (1.0 - gap_b)
  return col * (1.0 - 0.75 * gap)[:, None], None


def _mat_wood(ctx: _Ctx):
  """Solid wood furniture; grain along axis _P_A, log centre offset _P_B/_P_C."""
  ga = ctx.par(_P_A).astype(np.int64)
  rest1 = np.array([1, 0, 0])[ga]
  rest2 = np.array([2, 2, 1])[ga]
  m = np.arange(len(ctx))
  p = ctx.p - ctx.lo
  along = p[m, ga]
  r1 = p[m, rest1] + ctx.par(_P_B)
  r2 = p[m, rest2] + ctx.par(_P_C)
  col = _wood_grain(ctx, along, r1, r2, ctx.par(_P_D), ctx.col(0), ctx.col(1),
                    tag=6)
  return col, None


def _mat_paint(ctx: _Ctx):
  """Painted panel. Style 1: cabinet (drawer + two doors), 2: door (two panels)."""
  col = ctx.col(0) * (1.0 + 0.03 * _fbm(ctx.room, ctx.q(), 7, ctx.fw, scale=2.0))[:, None]
  style = ctx.par(_P_STYLE)
  front = ctx.front() & (style > 0)
  groove = np.zeros(len(ctx), np.float32)
  if front.any():
    c = ctx.sub(front)
    u, v, su, sv, fw = c.u, c.v, c.su, c.sv, c.fw
    hw = 0.003
    cab = c.par(_P_STYLE) == 1
    # Cabinet: drawer band at 22 % of the height, doors split at the middle.
    g = np.zeros(len(c), np.float32)
    gv1 = _lines((v - 0.22 * sv) / sv, hw / sv, fw / sv)
    gu1 = _lines((u - 0.5 * su) / su, hw / su, fw / su) * (v > 0.22 * sv)
    inset = 0.02
    frame = _lines((u - inset) / (su - 2 * inset), hw / su, fw / su) + \
        _lines((v - inset) / (sv - 2 * inset), hw / sv, fw / sv)
    frame *= (u > inset - 0.01) & (u < su - inset + 0.01) & (v > inset - 0.01) & \
        (v < sv - inset + 0.01)
    g = np.where(cab, np.maximum.reduce([gv1, gu1, frame]), g)
    # Door: two recessed panels (upper and lower), outlines only.
    for v0, v1 in ((0.1, 0.45), (0.55, 0.9)):
      inside_u = (u > 0.2 * su) & (u < 0.8 * su)
      inside_v = (v > v0 * sv) & (v < v1 * sv)
      lu = np.maximum(_lines((u - 0.2 * su) / su, hw / su, fw / su),
                      _lines((u - 0.8 * su) / su, hw / su, fw / su)) * inside_v
      lv = np.maximum(_lines((v - v0 * sv) / sv, hw / sv, fw / sv),
                      _lines((v - v1 * sv) / sv, hw / sv, fw / sv)) * inside_u
      g = np.where(~cab, np.maximum(g, np.maximum(lu, lv)), g)
    groove[front] = np.clip(g, 0, 1)
  return col * (1.0 - 0.6 * groove)[:, None], None


def _cosine_palette(t, hue):
  """Colourful palette [M,3] (sRGB-ish, converted by the caller)."""
  ph = np.array([0.0, 0.33, 0.67], np.float32)
  return 0.5 + 0.5 * np.cos(_TWO_PI * (t[:, None] + hue[:, None] + ph[None, :]))


def _canvas(ctx: _Ctx, s, t):
  """Picture content at normalised canvas coordinates s (right), t (down) in [0, 1]."""
  style = ctx.par(_P_STYLE).astype(np.int64)
  hue = ctx.par(_P_A)
  out = np.zeros((len(ctx), 3), np.float32)
  sw = ctx.fw / np.maximum(ctx.su, 0.1)    # filter width in canvas units.
  q = np.stack([s * 0.5 + ctx.par(_P_B) * 10, t * 0.5, ctx.par(_P_C) * 10], 1)
  # 0: abstract colour field (warped noise through a cosine palette).
  m = style == 0
  if m.any():
    w1 = _fbm(ctx.room, q[m], 5, octaves=4)
    w2 = _fbm(ctx.room, q[m] + 1.5 * w1[:, None], 6, octaves=5)
    out[m] = _srgb_to_linear(_cosine_palette(0.6 * w2 + 0.3 * s[m], hue[m]))
  # 1: Mondrian-like grid of coloured rectangles with black bars.
  m = style == 1
  if m.any():
    sm, tm, pm = s[m], t[m], ctx.params[m]
    xs = np.sort(pm[:, [_P_B, _P_C]] * 0.7 + 0.15, axis=1)
    ys = np.sort(pm[:, [_P_D, _P_A]] * 0.7 + 0.15, axis=1)
    ci = (sm[:, None] > xs).sum(1)
    cj = (tm[:, None] > ys).sum(1)
    pal = _srgb_to_linear(np.array(
        [[0.93, 0.91, 0.86], [0.85, 0.1, 0.1], [0.1, 0.2, 0.7], [0.95, 0.8, 0.1],
         [0.93, 0.91, 0.86]], np.float32))
    k = (_hash01(ci, cj, None, 1) * 5).astype(np.int64) % 5
    col = pal[k]
    bar = np.zeros(len(sm), np.float32)
    for c in range(2):
      bar = np.maximum(bar, _lines(sm - xs[:, c], 0.012, sw[m]))
      bar = np.maximum(bar, _lines(tm - ys[:, c], 0.012, sw[m]))
    out[m] = col * (1.0 - bar)[:, None] + 0.01 * bar[:, None]
  # 2: landscape: sky, sun, mountain ridge, fields with furrows.
  m = style == 2
  if m.any():
    sm, tm, hm = s[m], t[m], hue[m]
    ridge = 0.45 + 0.08 * np.sin(sm * 9.0 + hm * 20) + 0.04 * np.sin(sm * 23.0 + 1.0)
    hill = 0.62 + 0.04 * np.sin(sm * 6.0 + hm * 7)
    sky = _mix(np.array([0.25, 0.45, 0.85], np.float32), np.array([0.95, 0.75, 0.55],
                                                                  np.float32), tm / 0.6)
    sun = 1.0 - _smoothstep(0.07, 0.08, np.hypot(sm - 0.3 - 0.4 * hm, tm - 0.22))
    sky = _mix(sky, np.array([1.0, 0.95, 0.7], np.float32), sun)
    mount = np.array([0.35, 0.35, 0.5], np.float32) * (0.8 + 0.4 * tm)[:, None]
    furrow = 0.85 + 0.15 * np.sin(_TWO_PI * (sm * 30 + tm * 80)) * \
        _atten(40.0, sw[m])
    field = _mix(np.array([0.35, 0.6, 0.2], np.float32), np.array([0.75, 0.65, 0.2],
                                                                   np.float32),
                 (np.sin(sm * 11 + tm * 5) > 0).astype(np.float32)) * furrow[:, None]
    col = np.where((tm < ridge)[:, None], sky, np.where((tm < hill)[:, None], mount, field))
    out[m] = _srgb_to_linear(np.clip(col, 0, 1))
  # 3: op-art concentric rings in two colours around an off-centre point.
  m = style == 3
  if m.any():
    sm, tm, hm = s[m], t[m], hue[m]
    r = np.hypot(sm - 0.35 - 0.3 * ctx.par(_P_B)[m], (tm - 0.5) * ctx.sv[m] / ctx.su[m])
    f = 14.0
    ring = 0.5 + 0.5 * np.sin(_TWO_PI * r * f) * _atten(f, sw[m])
    c0 = _srgb_to_linear(_cosine_palette(np.zeros_like(sm), hm))
    c1 = _srgb_to_linear(_cosine_palette(np.full_like(sm, 0.5), hm))
    out[m] = _mix(c0, c1, ring)
  return out


def _mat_picture(ctx: _Ctx):
  """Framed picture: frame colour on all faces, mat + canvas on the front face."""
  col = ctx.col(0) * (1.0 + 0.05 * _fbm(ctx.room, ctx.q(), 6, ctx.fw, scale=4.0))[:, None]
  front = ctx.front()
  if front.any():
    c = ctx.sub(front)
    fb = c.par(_P_E)           # frame width (m).
    mat = c.par(_P_F)          # mat (passe-partout) width (m).
    u = np.where(c.par(_P_FLIP) > 0, c.su - c.u, c.u)
    e = np.minimum.reduce([u, c.su - u, c.v, c.sv - c.v])   # distance to the outer edge.
    inner_lo = fb + mat
    s = (u - inner_lo) / np.maximum(c.su - 2 * inner_lo, 0.05)
    t = (c.v - inner_lo) / np.maximum(c.sv - 2 * inner_lo, 0.05)
    canvas = _canvas(c, np.clip(s, 0, 1), np.clip(t, 0, 1))
    fcol = col[front]
    # Bevel: the frame is lighter near its inner edge, darker near the outer edge.
    bevel = 0.75 + 0.5 * np.clip(e / np.maximum(fb, 1e-3), 0, 1)
    fcol = fcol * bevel[:, None]
    a_mat = _smoothstep(fb - c.fw, fb + c.fw, e)
    a_can = _smoothstep(inner_lo - c.fw, inner_lo + c.fw, e)
    out = _mix(fcol, c.col(1), a_mat)
    out = _mix(out, canvas, a_can)
    col[front] = out
  return col, None


def _mat_light_panel(ctx: _Ctx):
  e = np.minimum.reduce([ctx.u, ctx.su - ctx.u, ctx.v, ctx.sv - ctx.v])
  inner = _smoothstep(0.035 - ctx.fw, 0.035 + ctx.fw, e)
  bottom = ctx.axis == 1
  emis = ctx.col(0) * (inner * bottom)[:, None]
  alb = ctx.col(1) * (1.0 - inner * bottom)[:, None]
  return alb, emis


def _mat_window(ctx: _Ctx):
  """Window: white frame and mullions around a bright sky with clouds and trees."""
  front = ctx.front()
  alb = ctx.col(1).copy()
  emis = np.zeros_like(alb)
  if front.any():
    c = ctx.sub(front)
    u = np.where(c.par(_P_FLIP) > 0, c.su - c.u, c.u)
    v = c.v
    fb = 0.06
    mul = 0.025
    e = np.minimum.reduce([u, c.su - u, v, c.sv - v])
    glass = _smoothstep(fb - c.fw, fb + c.fw, e)
    mu = _lines((u - 0.5 * c.su) / c.su, mul / c.su, c.fw / c.su)
    mv = _lines((v - 0.4 * c.sv) / c.sv, mul / c.sv, c.fw / c.sv)
    glass = glass * (1.0 - mu) * (1.0 - mv)
    t = v / c.sv
    s = u / c.su
    sky = _mix(np.array([0.35, 0.55, 1.0], np.float32),
               np.array([0.85, 0.92, 1.0], np.float32), np.clip(t * 1.3, 0, 1))
    q = np.stack([s * 3.0 + c.par(_P_A) * 5, t * 6.0, c.par(_P_B) * 5], 1)
    cloud = _smoothstep(0.1, 0.6, _fbm(c.room, q, 7, octaves=6) + 0.3 - t)
    sky = _mix(sky, np.array([1.0, 1.0, 1.0], np.float32), cloud)
    tree_h = 0.72 + 0.08 * np.sin(s * 17 + c.par(_P_A) * 9) + 0.05 * np.sin(s * 43)
    trees = _smoothstep(tree_h - 0.01, tree_h + 0.01, t)
    sky = _mix(sky, np.array([0.12, 0.3, 0.1], np.float32), trees)
    emis[front] = sky * c.col(0) * glass[:, None]
    alb[front] = c.col(1) * (1.0 - glass)[:, None]
  return alb, emis


def _mat_books(ctx: _Ctx):
  """Bookshelf: wood carcass; the front face shows shelves filled with book spines."""
  alb, _ = _mat_wood(ctx)
  front = ctx.front()
  if front.any():
    c = ctx.sub(front)
    u, v, su, sv, fw = c.u, c.v, c.su, c.sv, c.fw
    side = 0.03
    shelf_h = c.par(_P_E)
    board = 0.025
    vv = v - side
    k = np.floor(vv / shelf_h)
    lv = vv - k * shelf_h                       # height within the shelf bay, from top.
    bay_h = shelf_h - board
    inside = (u > side) & (u < su - side) & (vv > 0) & (v < sv - side) & (lv < bay_h)
    book_w = 0.035
    uu = u - side + _hash01(k, None, None, 31) * book_w
    bi = np.floor(uu / book_w)
    r1 = _hash01(bi, k, None, 32)
    r2 = _hash01(bi, k, None, 33)
    r3 = _hash01(bi, k, None, 34)
    height = bay_h * (0.55 + 0.4 * r2)
    top = bay_h - height
    hue = r1
    pal = _srgb_to_linear(_cosine_palette(hue, np.zeros_like(hue)))
    pal = pal * (0.35 + 0.6 * r2)[:, None] + 0.04
    label = _lines((lv - top - 0.25 * height) / np.maximum(height, 0.05),
                   0.03, fw / np.maximum(height, 0.05))
    pal = _mix(pal, np.array([0.8, 0.75, 0.55], np.float32), 0.7 * label)
    gap = _lines(uu / book_w, 0.06, fw / book_w)
    pal = pal * (1.0 - 0.7 * gap)[:, None]
    back = c.col(2) * 0.25
    bay_soft = _smoothstep(top - fw, top + fw, lv) * (r3 > 0.08)
    bay = _mix(back, pal, bay_soft)
    out = alb[front].copy()
    out[inside] = bay[inside]
    alb[front] = out
  return alb, None


def _mat_metal(ctx: _Ctx):
  n = _fbm(ctx.room, ctx.q() * np.array([1.0, 30.0, 1.0], np.float32), 3)
  return ctx.col(0) * (1.0 + 0.08 * n)[:, None], None


def _mat_rug(ctx: _Ctx):
  """Rug: border bands and a diamond lattice, woven."""
  u, v, su, sv, fw = ctx.u, ctx.v, ctx.su, ctx.sv, ctx.fw
  e = np.minimum.reduce([u, su - u, v, sv - v])
  c0, c1, c2, c3 = ctx.col(0), ctx.col(1), ctx.col(2), ctx.col(3)
  band1 = _smoothstep(0.06 - fw, 0.06 + fw, e) - _smoothstep(0.14 - fw, 0.14 + fw, e)
  band2 = _smoothstep(0.18 - fw, 0.18 + fw, e) - _smoothstep(0.2 - fw, 0.2 + fw, e)
  p = 0.25
  du = ((u - 0.5 * su) / p) % 1.0 - 0.5
  dv = ((v - 0.5 * sv) / p) % 1.0 - 0.5
  d = np.abs(du) + np.abs(dv)
  ww = fw / p
  dia = _smoothstep(0.3 - ww, 0.3 + ww, d) - _smoothstep(0.4 - ww, 0.4 + ww, d)
  core = 1.0 - _smoothstep(0.1 - ww, 0.1 + ww, d)
  col = _mix(c0, c2, np.clip(dia, 0, 1) * (e > 0.2))
  col = _mix(col, c3, core * (e > 0.2))
  col = _mix(col, c1, np.clip(band1 + band2, 0, 1))
  return col * _weave(ctx, u, v, 0.005)[:, None], None


def _mat_checker(ctx: _Ctx):
  period = np.maximum(ctx.par(_P_A), 0.02)
  p = (ctx.p - ctx.lo) / period[:, None]
  w = ctx.fw / period
  sq = [_lines(p[:, i] * 0.5, 0.25, 0.5 * w) for i in range(3)]
  x = sq[0] * (1 - sq[1]) + sq[1] * (1 - sq[0])
  x = x * (1 - sq[2]) + sq[2] * (1 - x)
  return _mix(ctx.col(0), ctx.col(1), x), None


def _mat_lampshade(ctx: _Ctx):
  stripes = 0.9 + 0.1 * np.sin(_TWO_PI * ctx.u / 0.02) * _atten(50.0, ctx.fw)
  glow = ctx.col(0) * stripes[:, None] * (ctx.axis != 1)[:, None]
  return ctx.col(1) * (ctx.axis == 1)[:, None], glow


def _mat_wall(ctx: _Ctx, fn):
  """Material `fn`; on room walls also a painted baseboard and an optional tiled wainscot."""
  alb, _ = fn(ctx)
  wall = (ctx.surf < _NUM_ROOM_FACES) & (ctx.axis != 1)
  floor_d = np.where(wall, ctx.hi[:, 1] - ctx.p[:, 1], np.inf)
  wains = ctx.par(_P_F)
  m = (wains > 0) & (floor_d < wains)
  if m.any():
    c = ctx.sub(m)
    # Tiles counted from the floor up so the grout aligns with the baseboard.
    alb[m] = _tile_albedo(c, c.u, c.hi[:, 1] - c.p[:, 1], np.full(len(c), 0.15, np.float32),
                          np.full(len(c), 0.004, np.float32), c.col(3),
                          c.col(3) * 0.85, c.col(2) * 0.8, 41)
    top = _lines((floor_d[m] - wains[m]) / 0.05, 0.15, c.fw / 0.05)
    alb[m] = _mix(alb[m], c.col(2), top)
  bb = floor_d < 0.1
  if bb.any():
    c = ctx.sub(bb)
    edge = _lines((floor_d[bb] - 0.085) / 0.05, 0.06, c.fw / 0.05)
    alb[bb] = c.col(2) * (1.0 - 0.35 * edge)[:, None]
  return alb, None


_MATERIALS: dict[int, Callable] = {
    _PLASTER: lambda c: _mat_wall(c, _mat_plaster),
    _WALLPAPER: lambda c: _mat_wall(c, _mat_wallpaper),
    _FLOOR_WOOD: _mat_floor_wood,
    _TILES: _mat_tiles,
    _CEIL_TILES: _mat_ceil_tiles,
    _FABRIC: _mat_fabric,
    _WOOD: _mat_wood,
    _PAINT: _mat_paint,
    _PICTURE: _mat_picture,
    _LIGHT_PANEL: _mat_light_panel,
    _WINDOW: _mat_window,
    _BOOKS: _mat_books,
    _METAL: _mat_metal,
    _RUG: _mat_rug,
    _CHECKER: _mat_checker,
    _LAMPSHADE: _mat_lampshade,
}


# ----------------------------------------------------------------------------------------
# Room generation.


class _Builder:
  """Accumulates boxes and their surfaces."""

  def __init__(self, rng):
    self.rng = rng
    self.lo, self.hi, self.names, self.shadow = [], [], [], []
    self.mat, self.cols, self.pars = [], [], []

  def surface(self, material, colors, **params):
    # The first colour of an emissive material is a linear radiance (may exceed 1).
    cols = [np.asarray(c, np.float32) if (i == 0 and material in _EMISSIVE)
            else _srgb_to_linear(c) for i, c in enumerate(colors)]
    while len(cols) < 4:
      cols.append(cols[-1])
    p = np.zeros(_NUM_PARAMS, np.float32)
    p[_P_OFFSET:_P_OFFSET + 3] = self.rng.uniform(-50, 50, 3)
    for k, val in params.items():
      p[_PARAM_NAMES[k]] = val
    self.mat.append(material)
    self.cols.append(np.stack(cols[:4]))
    self.pars.append(p)

  def box(self, name, lo, hi, material, colors, shadow=True, **params):
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    self.lo.append(np.minimum(lo, hi))
    self.hi.append(np.maximum(lo, hi))
    self.names.append(name)
    self.shadow.append(shadow)
    self.surface(material, colors, **params)


_PARAM_NAMES = dict(style=_P_STYLE, front=_P_FRONT, a=_P_A, b=_P_B, c=_P_C, d=_P_D, e=_P_E,
                    f=_P_F, flip=_P_FLIP)


def _overlaps(lo, hi, placed, margin):
  for plo, phi in placed:
    if np.all(lo[[0, 2]] < phi[[0, 2]] + margin) and np.all(hi[[0, 2]] > plo[[0, 2]] - margin):
      return True
  return False


def make_room(seed: int = 0) -> Room:
  """Builds the procedural room for `seed` (0 is the default demo room).

  Every room has a floor at y = 0, a front wall at z = 0 and is centred on x = 0, so the
  fixed `default_camera` is inside it and sees the back wall; other seeds vary the
  dimensions, the layout (which side wall holds what), materials, colours and pictures.
  """
  seed = int(seed)
  rng = np.random.default_rng([seed, 20240611])
  demo = seed == 0
  jit = 0.0 if demo else 1.0

  def pick(options, default):
    return default if demo else options[rng.integers(len(options))]

  width = 6.0 + jit * rng.uniform(-0.4, 0.4)
  height = 3.0 + jit * rng.uniform(-0.2, 0.2)
  depth = 7.0 + jit * rng.uniform(-0.4, 0.4)
  x0, x1 = -width / 2, width / 2
  ceil = -height
  b = _Builder(rng)

  # --- Room faces: left, right, ceiling, floor, front, back. -----------------------------
  wall_hue = rng.uniform(0, 1)
  wall_col = (0.86, 0.82, 0.74) if demo else _hsv(wall_hue, rng.uniform(0.05, 0.3),
                                                   rng.uniform(0.65, 0.9))
  paper = [(0.78, 0.72, 0.58), (0.62, 0.42, 0.36), (0.35, 0.45, 0.38)] if demo else [
      _hsv(wall_hue + 0.5, rng.uniform(0.15, 0.4), rng.uniform(0.6, 0.85)),
      _hsv(wall_hue + rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.6)),
      _hsv(wall_hue + rng.uniform(0, 1), rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6))]
  skirting = (0.92, 0.91, 0.88)
  wains_col = (0.55, 0.7, 0.78) if demo else _hsv(rng.uniform(0, 1), 0.35, 0.75)
  side_walls = [_PLASTER, _PLASTER] if demo else [pick([_PLASTER, _WALLPAPER], 0)
                                                  for _ in range(2)]
  back_wall = _WALLPAPER if demo else pick([_PLASTER, _WALLPAPER], 0)
  wainscot_side = 1 if demo else int(rng.integers(-1, 2))   # -1: none, 0 left, 1 right.
  for side in range(2):
    mat = side_walls[side]
    cols = paper if mat == _WALLPAPER else [wall_col, wall_col]
    b.surface(mat, [cols[0], cols[1], skirting, wains_col], a=rng.uniform(0.12, 0.2),
              f=(rng.uniform(0.9, 1.2) if side == wainscot_side else 0.0))
  ceil_mat = _CEIL_TILES if demo else pick([_PLASTER, _CEIL_TILES], 0)
  b.surface(ceil_mat, [(0.9, 0.9, 0.88), (0.75, 0.75, 0.76)], a=0.6)
  floor_mat = _FLOOR_WOOD if demo else pick([_FLOOR_WOOD, _FLOOR_WOOD, _TILES], 0)
  if floor_mat == _FLOOR_WOOD:
    wood_h = 0.08 if demo else rng.uniform(0.04, 0.12)
    b.surface(_FLOOR_WOOD, [_hsv(wood_h, 0.45, 0.72), _hsv(wood_h - 0.01, 0.65, 0.42),
                            _hsv(wood_h + 0.02, 0.5, 0.6)],
              a=rng.uniform(0.13, 0.2), b=rng.uniform(1.2, 2.0), c=rng.uniform(20, 35))
  else:
    tile_h = rng.uniform(0, 1)
    b.surface(_TILES, [_hsv(tile_h, 0.15, 0.85), _hsv(tile_h + 0.05, 0.3, 0.6),
                       (0.5, 0.5, 0.48)],
              a=rng.uniform(0.3, 0.5), b=0.006)
  b.surface(_PLASTER, [wall_col], f=0.0)                          # front wall
  b.surface(back_wall, [paper[0], paper[1], skirting, wains_col] if back_wall == _WALLPAPER
            else [wall_col, wall_col, skirting, wains_col], a=rng.uniform(0.12, 0.2),
            f=0.0)

  placed = []   # floor footprints (lo, hi) for overlap tests.

  def wood_cols(h=None, dark=False):
    h = rng.uniform(0.04, 0.1) if h is None else h
    v = 0.35 if dark else 0.62
    return [_hsv(h, 0.5, v), _hsv(h - 0.01, 0.7, v * 0.55)]

  # --- Sofa along the back wall (demo) or a side wall. -----------------------------------
  sofa_wall = 2 if demo else pick([2, 2, 0, 1], 2)   # 0 left, 1 right, 2 back.
  sofa_len = 2.2 + jit * rng.uniform(-0.2, 0.3)
  sofa_col = (0.2, 0.33, 0.55) if demo else _hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.7),
                                                  rng.uniform(0.3, 0.6))
  sofa_c2 = (0.75, 0.62, 0.3) if demo else _hsv(rng.uniform(0, 1), 0.5, 0.7)
  sd = 0.9
  if sofa_wall == 2:
    sc = -0.1 + jit * rng.uniform(-0.8, 0.8)
    along = (sc - sofa_len / 2, sc + sofa_len / 2)
    to_xz = lambda a, d: (a, depth - d)
  else:
    sc = depth - 2.6 + jit * rng.uniform(-0.8, 0.5)
    along = (sc - sofa_len / 2, sc + sofa_len / 2)
    if sofa_wall == 0:
      to_xz = lambda a, d: (x0 + d, a)
    else:
      to_xz = lambda a, d: (x1 - d, a)

  def sofa_box(name, a0, a1, d0, d1, y0, y1, **kw):
    xa, za = to_xz(a0, d0)
    xb, zb = to_xz(a1, d1)
    b.box(name, (xa, y0, za), (xb, y1, zb), _FABRIC, [sofa_col, sofa_c2], a=0.09, **kw)

  a0, a1 = along
  sofa_box("sofa_base", a0 + 0.18, a1 - 0.18, 0.05, sd, -0.28, -0.06, b=0.0)
  for i in range(3):    # seat cushions with small gaps
    l = (a1 - a0 - 0.36) / 3
    sofa_box("sofa_cushion", a0 + 0.18 + i * l + 0.005, a0 + 0.18 + (i + 1) * l - 0.005,
             0.22, sd - 0.02, -0.44, -0.28, b=0.0)
  sofa_box("sofa_back", a0 + 0.18, a1 - 0.18, 0.02, 0.24, -0.85, -0.28, b=(a1 - a0 - 0.36) / 3)
  sofa_box("sofa_arm", a0, a0 + 0.18, 0.02, sd, -0.62, -0.06, b=0.0)
  sofa_box("sofa_arm", a1 - 0.18, a1, 0.02, sd, -0.62, -0.06, b=0.0)
  for a in (a0 + 0.05, a1 - 0.09):
    for d in (0.08, sd - 0.08):
      xa, za = to_xz(a, d)
      xb, zb = to_xz(a + 0.04, d + 0.04)
      b.box("sofa_foot", (xa, -0.06, za), (xb, 0.0, zb), _WOOD, wood_cols(dark=True),
            a=1, d=30)
  slo = np.minimum(np.array([*to_xz(a0, 0)]), np.array([*to_xz(a1, sd)]))
  shi = np.maximum(np.array([*to_xz(a0, 0)]), np.array([*to_xz(a1, sd)]))
  placed.append((np.array([slo[0], 0, slo[1]]), np.array([shi[0], 0, shi[1]])))

  # --- Table on a rug in the middle of the room. -----------------------------------------
  tx = 0.2 + jit * rng.uniform(-0.9, 0.9)
  tz = 4.3 + jit * rng.uniform(-0.6, 0.3)
  tw, tdp = 1.4 + jit * rng.uniform(-0.2, 0.2), 0.8 + jit * rng.uniform(-0.1, 0.1)
  th = 0.75 + jit * rng.uniform(-0.03, 0.03)
  if sofa_wall == 2:
    tz = min(tz, depth - sd - 0.6 - tdp / 2)
  elif sofa_wall == 0:
    tx = max(tx, x0 + sd + 0.6 + tw / 2)
  else:
    tx = min(tx, x1 - sd - 0.6 - tw / 2)
  has_rug = demo or rng.uniform() < 0.8
  if has_rug:
    rc = [(0.6, 0.12, 0.1), (0.85, 0.75, 0.5), (0.12, 0.2, 0.4), (0.9, 0.85, 0.7)] if demo \
        else [_hsv(rng.uniform(0, 1), 0.6, 0.5), _hsv(rng.uniform(0, 1), 0.4, 0.8),
              _hsv(rng.uniform(0, 1), 0.6, 0.35), _hsv(rng.uniform(0, 1), 0.2, 0.85)]
    b.box("rug", (tx - tw / 2 - 0.6, -0.012, tz - tdp / 2 - 0.5),
          (tx + tw / 2 + 0.6, 0.0, tz + tdp / 2 + 0.5), _RUG, rc)
  tcol = wood_cols(0.07 if demo else None)
  b.box("table_top", (tx - tw / 2, -th, tz - tdp / 2), (tx + tw / 2, -th + 0.045,
                                                        tz + tdp / 2),
        _WOOD, tcol, a=0, b=0.4, c=0.25, d=30)
  for sx in (-1, 1):
    for sz in (-1, 1):
      lx = tx + sx * (tw / 2 - 0.08)
      lz = tz + sz * (tdp / 2 - 0.08)
      b.box("table_leg", (lx - 0.03, -th + 0.045, lz - 0.03), (lx + 0.03, 0.0, lz + 0.03),
            _WOOD, tcol, a=1, b=0.2, c=0.3, d=30)
  placed.append((np.array([tx - tw / 2, 0, tz - tdp / 2]),
                 np.array([tx + tw / 2, 0, tz + tdp / 2])))
  # Things on the table: a book stack and a bowl-ish block.
  b.box("table_book", (tx - 0.45, -th - 0.05, tz - 0.2), (tx - 0.15, -th, tz + 0.02), _PAINT,
        [_hsv(rng.uniform(0, 1), 0.6, 0.55)])
  b.box("table_book", (tx - 0.42, -th - 0.09, tz - 0.16), (tx - 0.18, -th - 0.05, tz - 0.0),
        _PAINT, [_hsv(rng.uniform(0, 1), 0.6, 0.6)])
  b.box("table_vase", (tx + 0.25, -th - 0.28, tz - 0.08), (tx + 0.37, -th, tz + 0.04),
        _CHECKER, [(0.9, 0.9, 0.85), (0.1, 0.35, 0.55)], a=0.04)

  # --- Side walls: one holds the cabinet and pictures, the other window + bookshelf. -----
  cab_side = 0 if demo else int(rng.integers(2))
  for side in range(2):
    wx = x0 if side == 0 else x1
    sgn = 1.0 if side == 0 else -1.0        # direction into the room.
    flip = float(side == 1)
    busy = (sofa_wall == side)
    if side != cab_side:
      # Window, and a bookshelf nearer the back (unless the sofa is there).
      wz0 = 2.2 + jit * rng.uniform(-0.3, 0.3)
      wz1 = wz0 + 1.4 + jit * rng.uniform(-0.2, 0.4)
      wy1 = -0.9
      wy0 = max(-2.3, ceil + 0.35)
      b.box("window", (wx, wy0, wz0), (wx + sgn * 0.05, wy1, wz1), _WINDOW,
            [(1.3, 1.3, 1.3), (0.92, 0.92, 0.9)], front=0, flip=flip,
            a=rng.uniform(0, 1), b=rng.uniform(0, 1))
      b.box("window_sill", (wx, wy1, wz0 - 0.1), (wx + sgn * 0.2, wy1 + 0.04, wz1 + 0.1),
            _PAINT, [(0.93, 0.93, 0.9)])
      if not busy:
        bw = 1.1 + jit * rng.uniform(-0.1, 0.3)
        bh = 2.05 if demo else min(rng.uniform(1.5, 2.2), height - 0.5)
        bz = depth - 1.9 + jit * rng.uniform(-0.4, 0.3)
        bz = max(bz, wz1 + 0.2 + bw / 2)
        blo = (wx, -bh, bz - bw / 2)
        bhi = (wx + sgn * 0.35, 0.0, bz + bw / 2)
        b.box("bookshelf", blo, bhi, _BOOKS, wood_cols(dark=True) + [(0.3, 0.25, 0.2)],
              front=0, a=1, b=0.3, c=0.2, d=30, e=bh / rng.integers(4, 6) if not demo
              else bh / 5)
        placed.append((np.array([min(blo[0], bhi[0]), 0, blo[2]]),
                       np.array([max(blo[0], bhi[0]), 0, bhi[2]])))
      continue
    # Cabinet near the back, pictures nearer the front. If the sofa stands against
    # this wall, the cabinet goes behind or in front of it (or is left out).
    cw = 1.2 + jit * rng.uniform(-0.2, 0.2)
    ch = 1.8 if demo else rng.uniform(0.9, 1.9)
    cz = depth - 1.6 + jit * rng.uniform(-0.5, 0.3)
    if busy:
      if along[1] + 0.15 + cw <= depth - 0.05:
        cz = along[1] + 0.15 + cw / 2
      elif along[0] - 0.15 - cw >= 1.75:
        cz = along[0] - 0.15 - cw / 2
      else:
        cz = None
    if cz is not None:
      ccol = (0.55, 0.6, 0.52) if demo else _hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.5),
                                                 rng.uniform(0.4, 0.85))
      clo = (wx, -ch, cz - cw / 2)
      chi = (wx + sgn * 0.5, 0.0, cz + cw / 2)
      b.box("cabinet", clo, chi, _PAINT, [ccol], style=1, front=0)
      fx = wx + sgn * 0.5
      for dz in (-0.08, 0.08):
        b.box("handle", (fx, -0.62 * ch, cz + dz - 0.015),
              (fx + sgn * 0.03, -0.62 * ch + 0.16, cz + dz + 0.015), _METAL,
              [(0.75, 0.75, 0.72)])
      b.box("handle", (fx, -0.89 * ch - 0.015, cz - 0.1),
            (fx + sgn * 0.03, -0.89 * ch + 0.015, cz + 0.1), _METAL, [(0.75, 0.75, 0.72)])
      lo = np.array([min(clo[0], chi[0]), 0, clo[2]])
      hi = np.array([max(clo[0], chi[0]), 0, chi[2]])
      placed.append((lo, hi))
      if ch < 1.3 or demo:   # something on top (a plant pot or box).
        b.box("cabinet_box", (wx + sgn * 0.1, -ch - 0.3, cz - 0.35),
              (wx + sgn * 0.4, -ch, cz - 0.05), _CHECKER,
              [(0.85, 0.3, 0.2), (0.95, 0.9, 0.8)], a=0.06)
    pic_z = [(1.8, 2.7), (2.9, 3.6)] if not busy else [(sc - 0.5, sc + 0.5)]
    for z0, z1 in pic_z:
      z0 += jit * rng.uniform(-0.1, 0.1)
      z1 += jit * rng.uniform(-0.1, 0.1)
      top = -(1.5 + (z1 - z0) * 0.45)
      bot = top + (z1 - z0) * 0.9
      _picture(b, rng, (wx, bot, z0), (wx + sgn * 0.035, top, z1), front=0, flip=flip)
    # Door near the front.
    if demo or rng.uniform() < 0.7:
      b.box("door", (wx, -2.05, 0.7), (wx + sgn * 0.04, 0.0, 1.6), _PAINT,
            [(0.9, 0.88, 0.84) if demo else _hsv(rng.uniform(0, 1), 0.2, 0.85)],
            style=2, front=0)
      b.box("handle", (wx + sgn * 0.04, -1.05, 1.45), (wx + sgn * 0.09, -1.0, 1.55),
            _METAL, [(0.8, 0.7, 0.4)])
  # --- Pictures on the back wall. --------------------------------------------------------
  n_back = 2 if demo else int(rng.integers(1, 4))
  span = (-2.0, 2.0) if sofa_wall != 2 else (along[0] - 0.2, along[1] + 0.2)
  cuts = np.linspace(span[0], span[1], n_back + 1)
  for i in range(n_back):
    c = 0.5 * (cuts[i] + cuts[i + 1])
    w = min(0.85 * (cuts[i + 1] - cuts[i]), 1.3) * (1.0 + jit * rng.uniform(-0.2, 0.0))
    hgt = (0.75 if demo else rng.uniform(0.45, 0.95)) * min(1.0, w * 1.2)
    bot = -1.15 - jit * rng.uniform(0, 0.3)
    top = bot - hgt
    top = max(top, ceil + 0.35)
    _picture(b, rng, (c - w / 2, bot, depth - 0.035), (c + w / 2, top, depth), front=2,
             flip=0.0, style=(i if demo else None))

  # --- Floor lamp in a free back corner. -------------------------------------------------
  lamp_z = depth - 0.35
  lamp_x = x1 - 0.35
  for cand in (x1 - 0.35, x0 + 0.35):
    if not _overlaps(np.array([cand - 0.2, 0, lamp_z - 0.2]),
                     np.array([cand + 0.2, 0, lamp_z + 0.2]), placed, 0.05):
      lamp_x = cand
      break
  lamp_top = -1.75
  b.box("lamp_base", (lamp_x - 0.15, -0.03, lamp_z - 0.15), (lamp_x + 0.15, 0.0, lamp_z + 0.15),
        _METAL, [(0.2, 0.2, 0.22)])
  b.box("lamp_pole", (lamp_x - 0.015, lamp_top + 0.05, lamp_z - 0.015),
        (lamp_x + 0.015, -0.03, lamp_z + 0.015), _METAL, [(0.2, 0.2, 0.22)])
  lamp_glow = (1.5, 1.1, 0.7)
  b.box("lamp_shade", (lamp_x - 0.2, lamp_top - 0.35, lamp_z - 0.2),
        (lamp_x + 0.2, lamp_top + 0.05, lamp_z + 0.2), _LAMPSHADE,
        [lamp_glow, (0.3, 0.25, 0.2)], shadow=False)
  placed.append((np.array([lamp_x - 0.25, 0, lamp_z - 0.25]),
                 np.array([lamp_x + 0.25, 0, lamp_z + 0.25])))

  # --- Free-standing cubes: a wooden crate and a coloured block, maybe stacked. ----------
  n_cubes = 2 if demo else int(rng.integers(2, 4))
  cube_specs = []
  for i in range(n_cubes):
    size = [0.5, 0.35, 0.3][i] * (1 + jit * rng.uniform(-0.2, 0.2))
    for _ in range(200):
      if demo:
        cx, cz = [(-1.6, 3.3), (1.9, 4.6), (0, 0)][i]
      else:
        cx = rng.uniform(x0 + 0.4, x1 - 0.4)
        cz = rng.uniform(2.3, depth - 0.6)
      lo = np.array([cx - size / 2, 0, cz - size / 2])
      hi = np.array([cx + size / 2, 0, cz + size / 2])
      if demo or not _overlaps(lo, hi, placed, 0.25):
        break
    else:
      continue
    placed.append((lo, hi))
    cube_specs.append((cx, cz, size))
    if i == 0:
      b.box("crate", (cx - size / 2, -size, cz - size / 2), (cx + size / 2, 0.0,
                                                             cz + size / 2),
            _WOOD, wood_cols(0.09), a=0, b=0.3, c=0.5, d=28)
    else:
      b.box("cube", (cx - size / 2, -size, cz - size / 2), (cx + size / 2, 0.0, cz + size / 2),
            _CHECKER, [_hsv(rng.uniform(0, 1), 0.7, 0.8), (0.95, 0.93, 0.88)],
            a=size / rng.integers(3, 6))
  if cube_specs and (demo or rng.uniform() < 0.5):
    cx, cz, size = cube_specs[0]
    s2 = 0.28
    b.box("cube_top", (cx - s2 / 2 + 0.05, -size - s2, cz - s2 / 2 - 0.03),
          (cx + s2 / 2 + 0.05, -size, cz + s2 / 2 - 0.03), _TILES,
          [(0.9, 0.88, 0.8), (0.3, 0.55, 0.6), (0.4, 0.4, 0.4)], a=0.07, b=0.006)

  # --- Ceiling light panel (emissive) with the main point light below it. ----------------
  pz = depth - 1.6
  pcol = (4.0, 3.9, 3.6)
  b.box("light_panel", (-0.6, ceil, pz - 0.3), (0.6, ceil + 0.03, pz + 0.3), _LIGHT_PANEL,
        [pcol, (0.8, 0.8, 0.8)], shadow=False)

  light_pos = np.array([[0.0, ceil + 0.12, pz], [lamp_x, lamp_top - 0.15, lamp_z],
                        [0.0, ceil + 0.2, 1.8]], np.float32)
  light_rgb = np.array([[9.0, 8.8, 8.2], [1.6, 1.2, 0.75], [3.0, 3.0, 3.0]], np.float32)
  light_shadow = np.array([True, True, False])

  # --- Noise waves. -----------------------------------------------------------------------
  kn = 10
  dirs = rng.normal(size=(kn, 3))
  dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
  freqs = 0.9 * 1.8 ** np.arange(kn) * rng.uniform(0.9, 1.1, kn)
  amps = 0.62 ** np.arange(kn)
  amps /= amps.sum() * 0.55
  phases = rng.uniform(0, 2 * np.pi, (_NUM_NOISE_TAGS, kn))

  lo_all = np.stack(b.lo).astype(np.float32)
  hi_all = np.stack(b.hi).astype(np.float32)
  return Room(
      seed=seed,
      bounds_min=np.array([x0, ceil, 0.0], np.float32),
      bounds_max=np.array([x1, 0.0, depth], np.float32),
      box_min=lo_all,
      box_max=hi_all,
      box_names=tuple(b.names),
      box_casts_shadow=np.array(b.shadow, bool),
      surface_material=np.array(b.mat, np.int64),
      surface_colors=np.stack(b.cols).astype(np.float32),
      surface_params=np.stack(b.pars).astype(np.float32),
      light_pos=light_pos,
      light_rgb=light_rgb,
      light_casts_shadow=light_shadow,
      ambient=np.array([0.16, 0.16, 0.17], np.float32),
      exposure=1.0,
      noise_vecs=(dirs * (2 * np.pi * freqs)[:, None]).astype(np.float32),
      noise_amp=amps.astype(np.float32),
      noise_phase=phases.astype(np.float32),
  )


def _picture(b: _Builder, rng, lo, hi, *, front, flip, style=None):
  frame_cols = [(0.25, 0.15, 0.08), (0.08, 0.08, 0.08), (0.75, 0.6, 0.3), (0.9, 0.9, 0.88)]
  fc = frame_cols[rng.integers(len(frame_cols))]
  style = int(rng.integers(4)) if style is None else style
  w = abs(hi[2 if front == 0 else 0] - lo[2 if front == 0 else 0])
  b.box("picture", lo, hi, _PICTURE, [fc, (0.92, 0.9, 0.85)], style=style, front=front,
        flip=flip, a=rng.uniform(0, 1), b=rng.uniform(0, 1), c=rng.uniform(0, 1),
        d=rng.uniform(0, 1), e=rng.uniform(0.03, 0.06), f=(rng.uniform(0.03, 0.08) * (w > 0.5)))


# ----------------------------------------------------------------------------------------
# Cameras.


def look_camera(position, yaw_deg: float = 0.0, pitch_deg: float = 0.0, *, width: int = 256,
                height: int = 144, hfov_deg: float = 70.0):
  """A level pinhole camera at `position` (world, metres) turned by yaw then pitched down.

  yaw 0 looks along +z, positive yaw turns toward +x; positive pitch looks down (+y).
  """
  yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
  fwd = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch),
                  math.cos(yaw) * math.cos(pitch)])
  right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
  down = np.cross(fwd, right)
  r = np.stack([right, down, fwd])
  c = np.asarray(position, np.float64)
  viewmat = np.eye(4)
  viewmat[:3, :3] = r
  viewmat[:3, 3] = -r @ c
  f = camera_lib.fx_from_hfov(hfov_deg, width)
  return camera_lib.make_camera(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=width,
                                height=height, viewmat=viewmat.astype(np.float32))


def default_camera(width: int = 256, height: int = 144, hfov_deg: float = 70.0):
  """The input-view camera: near the front wall, 2.1 m up, looking at the back wall.

  It sits at `DEFAULT_CAMERA_POSITION`, faces +z and is pitched down by
  `DEFAULT_CAMERA_PITCH_DEG`; square pixels, principal point at the image centre.
  """
  return look_camera(DEFAULT_CAMERA_POSITION, 0.0, DEFAULT_CAMERA_PITCH_DEG, width=width,
                     height=height, hfov_deg=hfov_deg)


# ----------------------------------------------------------------------------------------
# Ray casting.


def _safe_inv(d):
  d = np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)
  return (1.0 / d).astype(np.float32)


def _trace(room: Room, o, d):
  """Closest hit of rays o + t d (o [3] or [N,3], d [N,3]); returns t, surf, axis."""
  inv = _safe_inv(d)
  o = np.asarray(o, np.float32)
  if o.ndim == 1:
    ox, oy, oz = (np.float32(x) for x in o)
  else:
    ox, oy, oz = (np.ascontiguousarray(o[:, i]) for i in range(3))
  ix, iy, iz = (np.ascontiguousarray(inv[:, i]) for i in range(3))
  n = d.shape[0]
  # Room interior: exit distance along each axis.
  lo, hi = room.bounds_min, room.bounds_max
  tfar = np.stack([np.where(ix > 0, (hi[0] - ox) * ix, (lo[0] - ox) * ix),
                   np.where(iy > 0, (hi[1] - oy) * iy, (lo[1] - oy) * iy),
                   np.where(iz > 0, (hi[2] - oz) * iz, (lo[2] - oz) * iz)], 1)
  axis = np.argmin(tfar, 1)
  t = tfar[np.arange(n), axis].astype(np.float32)
  surf = 2 * axis + (d[np.arange(n), axis] > 0)
  for k in range(room.num_boxes):
    bl, bh = room.box_min[k], room.box_max[k]
    tx1, tx2 = (bl[0] - ox) * ix, (bh[0] - ox) * ix
    ty1, ty2 = (bl[1] - oy) * iy, (bh[1] - oy) * iy
    tz1, tz2 = (bl[2] - oz) * iz, (bh[2] - oz) * iz
    nx, fx_ = np.minimum(tx1, tx2), np.maximum(tx1, tx2)
    ny, fy_ = np.minimum(ty1, ty2), np.maximum(ty1, ty2)
    nz, fz_ = np.minimum(tz1, tz2), np.maximum(tz1, tz2)
    tn = np.maximum(np.maximum(nx, ny), nz)
    tf = np.minimum(np.minimum(fx_, fy_), fz_)
    hit = (tn <= tf) & (tn > _EPS) & (tn < t)
    idx = np.flatnonzero(hit)
    if idx.size:
      t[idx] = tn[idx]
      surf[idx] = _NUM_ROOM_FACES + k
      axis[idx] = np.argmax(np.stack([nx[idx], ny[idx], nz[idx]], 1), 1)
  return t, surf, axis


def _occluded(room: Room, o, d, boxes):
  """Any-hit of segments o + t d, t in (0, 1), against the listed boxes."""
  inv = _safe_inv(d)
  ox, oy, oz = (np.ascontiguousarray(o[:, i]) for i in range(3))
  ix, iy, iz = (np.ascontiguousarray(inv[:, i]) for i in range(3))
  occ = np.zeros(d.shape[0], bool)
  for k in boxes:
    bl, bh = room.box_min[k], room.box_max[k]
    tx1, tx2 = (bl[0] - ox) * ix, (bh[0] - ox) * ix
    ty1, ty2 = (bl[1] - oy) * iy, (bh[1] - oy) * iy
    tz1, tz2 = (bl[2] - oz) * iz, (bh[2] - oz) * iz
    tn = np.maximum(np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)),
                    np.minimum(tz1, tz2))
    tf = np.minimum(np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)),
                    np.maximum(tz1, tz2))
    occ |= (tn <= tf) & (tf > 0.0) & (tn < 1.0)
  return occ


def _surface_bounds(room: Room, surf):
  lo = np.concatenate([np.broadcast_to(room.bounds_min, (_NUM_ROOM_FACES, 3)), room.box_min])
  hi = np.concatenate([np.broadcast_to(room.bounds_max, (_NUM_ROOM_FACES, 3)), room.box_max])
  return lo[surf], hi[surf]


def _shade(room: Room, o, d, t, surf, axis, pix_angle):
  """Linear radiance [N,3] of the hits."""
  n_rays = d.shape[0]
  m = np.arange(n_rays)
  p = (o + t[:, None] * d).astype(np.float32)
  dax = d[m, axis]
  nsign = np.where(dax > 0, -1.0, 1.0).astype(np.float32)
  dlen = np.linalg.norm(d, axis=1)
  cos = np.abs(dax) / dlen
  fw = (t * dlen * pix_angle / np.sqrt(np.maximum(cos, 0.05))).astype(np.float32)
  lo, hi = _surface_bounds(room, surf)
  mat = room.surface_material[surf]
  albedo = np.zeros((n_rays, 3), np.float32)
  emis = np.zeros((n_rays, 3), np.float32)
  order = np.argsort(mat, kind="stable")
  bounds = np.searchsorted(mat[order], np.arange(len(_MATERIALS) + 1))
  for mid in range(len(_MATERIALS)):
    idx = order[bounds[mid]:bounds[mid + 1]]
    if idx.size == 0:
      continue
    ctx = _Ctx(room, p[idx], axis[idx], nsign[idx], surf[idx], fw[idx], lo[idx], hi[idx])
    a, e = _MATERIALS[mid](ctx)
    albedo[idx] = a
    if e is not None:
      emis[idx] = e

  # Lambertian lighting from the point lights, with hard shadows from the boxes.
  normal = np.zeros((n_rays, 3), np.float32)
  normal[m, axis] = nsign
  irr = np.broadcast_to(room.ambient, (n_rays, 3)).copy()
  # Crude bounce light: ceilings (normal +y, facing down) see the lit floor.
  irr *= (1.0 + 0.6 * np.maximum(normal[:, 1], 0.0) + 0.15 * np.maximum(-normal[:, 1], 0.0)
          )[:, None]
  lit_mask = np.any(albedo > 0, axis=1)
  shadow_boxes = np.flatnonzero(room.box_casts_shadow)
  for lp, lc, cast in zip(room.light_pos, room.light_rgb, room.light_casts_shadow):
    lv = lp[None, :] - p
    r2 = np.sum(lv * lv, 1)
    ndl = nsign * lv[m, axis] / np.sqrt(r2)
    ok = lit_mask & (ndl > 0)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
      continue
    vis = np.ones(idx.size, np.float32)
    if cast:
      o_s = p[idx] + 2e-3 * normal[idx]
      occ = _occluded(room, o_s, lv[idx] - 2e-3 * normal[idx], shadow_boxes)
      vis = np.where(occ, np.float32(0.0), vis)
    e = (ndl[idx] * vis / (r2[idx] + 0.3))[:, None] * lc[None, :]
    irr[idx] += e

  # Ambient occlusion: darken room corners and the floor around furniture feet.
  ao = np.ones(n_rays, np.float32)
  rm = np.flatnonzero(surf < _NUM_ROOM_FACES)
  if rm.size:
    pr = p[rm]
    dd = np.minimum(pr - room.bounds_min, room.bounds_max - pr)
    dd[np.arange(rm.size), axis[rm]] = np.inf
    ao[rm] = 1.0 - 0.35 * np.exp(-np.min(dd, 1) / 0.35)
  up = np.flatnonzero((axis == 1) & (nsign < 0) & lit_mask)
  if up.size:
    pu = p[up]
    fac = np.ones(up.size, np.float32)
    for k in range(room.num_boxes):
      bl, bh = room.box_min[k], room.box_max[k]
      if bh[1] - bl[1] < 0.02:
        continue
      near = np.abs(pu[:, 1] - bh[1]) < 0.02
      if not near.any():
        continue
      ddx = np.maximum(np.maximum(bl[0] - pu[:, 0], pu[:, 0] - bh[0]), 0)
      ddz = np.maximum(np.maximum(bl[2] - pu[:, 2], pu[:, 2] - bh[2]), 0)
      dist = np.sqrt(ddx * ddx + ddz * ddz)
      fac *= np.where(near, 1.0 - 0.5 * np.exp(-dist / 0.1), 1.0)
    ao[up] *= fac
  return (albedo * irr * ao[:, None] + emis) * np.float32(room.exposure)


def _camera_fields(camera):
  fx = float(np.asarray(camera.fx))
  fy = float(np.asarray(camera.fy))
  cx = float(np.asarray(camera.cx))
  cy = float(np.asarray(camera.cy))
  viewmat = np.asarray(camera.viewmat, np.float64)
  return fx, fy, cx, cy, viewmat, int(camera.width), int(camera.height)


def _rays(fx, fy, cx, cy, viewmat, u, v):
  """World origin [3] and directions [N,3] with unit camera z (so t is camera depth)."""
  r = viewmat[:3, :3]
  o = -r.T @ viewmat[:3, 3]
  xc = ((np.asarray(u, np.float64) - cx) / fx).astype(np.float32)
  yc = ((np.asarray(v, np.float64) - cy) / fy).astype(np.float32)
  d = np.empty((xc.size, 3), np.float32)
  for i in range(3):   # d_world = R^T d_cam with d_cam = (xc, yc, 1).
    d[:, i] = np.float32(r[0, i]) * xc + np.float32(r[1, i]) * yc + np.float32(r[2, i])
  return o.astype(np.float32), d


def render_view(room: Room, camera, *, supersample: int = 3, psf_sigma_px: float = 0.5):
  """Renders `room` from `camera`.

  Colour is the image a real camera records: the scene radiance blurred by the
  camera's point-spread function (an isotropic Gaussian of `psf_sigma_px` output
  pixels, standing in for lens, sensor and demosaicing blur), then integrated over
  each pixel (the average of an s x s grid of samples), all in linear light.
  The PSF makes views band-limited like real photographs; without it (0) a box
  filtered render aliases, and even an exact homography warp of one view predicts a
  rotated view only to about 27-29 dB PSNR at 256x144 (36-37 dB with the PSF).

  Args:
    room: from `make_room`.
    camera: `fd_jax.render.camera.Camera` (or anything with its fields); must be inside the room.
    supersample: s >= 1, samples per pixel along each axis.
    psf_sigma_px: standard deviation of the camera PSF in output pixels (>= 0).

  Returns:
    rgb: [H, W, 3] float32 in [0, 1], sRGB-encoded.
    depth: [H, W] float32, camera-space z (metres) of the first hit of the ray through
      each pixel centre (not averaged, so depth edges stay exact).
  """
  ss = int(supersample)
  if ss < 1:
    raise ValueError(f"supersample must be >= 1, got {supersample}")
  if not psf_sigma_px >= 0:
    raise ValueError(f"psf_sigma_px must be >= 0, got {psf_sigma_px}")
  fx, fy, cx, cy, viewmat, w, h = _camera_fields(camera)
  # The PSF reaches `m` pixels beyond the frame: render that margin, crop after blurring.
  m = int(math.ceil(3.0 * psf_sigma_px))
  hm, wm = h + 2 * m, w + 2 * m
  offs = (np.arange(ss, dtype=np.float64) + 0.5) / ss
  uu = (np.arange(-m, w + m)[None, None, :, None] + offs[None, None, None, :])
  vv = (np.arange(-m, h + m)[:, None, None, None] + offs[None, :, None, None])
  uu, vv = np.broadcast_arrays(uu, vv)
  o, d = _rays(fx, fy, cx, cy, viewmat, uu.ravel(), vv.ravel())
  pix_angle = 1.0 / (0.5 * (fx + fy) * ss)
  rgb = np.zeros((hm * ss * wm * ss, 3), np.float32)
  chunk = 1 << 17
  for s0 in range(0, d.shape[0], chunk):
    dd = d[s0:s0 + chunk]
    t, surf, axis = _trace(room, o, dd)
    lin = _shade(room, o, dd, t, surf, axis, pix_angle)
    rgb[s0:s0 + chunk] = np.clip(lin, 0.0, 1.0)
  rgb = rgb.reshape(hm * ss, wm * ss, 3)
  if psf_sigma_px > 0:
    rgb = cv2.GaussianBlur(rgb, (0, 0), psf_sigma_px * ss, borderType=cv2.BORDER_REFLECT)
  rgb = rgb.reshape(hm, ss, wm, ss, 3).mean(axis=(1, 3))[m:m + h, m:m + w]
  # Depth from the pixel-centre rays.
  uc, vc = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
  oc, dcen = _rays(fx, fy, cx, cy, viewmat, uc.ravel(), vc.ravel())
  depth = np.empty(h * w, np.float32)
  for s0 in range(0, dcen.shape[0], chunk):
    depth[s0:s0 + chunk] = _trace(room, oc, dcen[s0:s0 + chunk])[0]
  return _linear_to_srgb(np.clip(rgb, 0.0, 1.0)), depth.reshape(h, w)


def render_yaw_views(room: Room, camera, angles_deg: Sequence[float], **kw):
  """Renders the views of `camera` yawed by each angle (degrees, + turns toward +x).

  Returns:
    {float(angle): (rgb [H,W,3], depth [H,W])} as from `render_view`.
  """
  out = {}
  for a in angles_deg:
    out[float(a)] = render_view(room, camera_lib.rotate_yaw(camera, float(a)), **kw)
  return out


_FLOOR_WORDS = {_FLOOR_WOOD: "a wooden floor", _TILES: "a tiled floor", _CHECKER: "a checkered floor"}
_WALL_WORDS = {_PLASTER: "plain painted walls", _WALLPAPER: "patterned wallpaper"}
_OBJECT_WORDS = (("sofa_base", "a sofa"), ("table_top", "a table with a vase and a book"),
                 ("bookshelf", "a bookshelf"), ("cabinet", "a cabinet"),
                 ("lamp_shade", "a floor lamp"), ("rug", "a rug"), ("picture", "a framed picture"),
                 ("window", "a bright window"), ("door", "a door"), ("crate", "a wooden crate"))


def describe(room: Room) -> str:
  """A one-sentence caption of the room (its floor, walls and furniture), e.g. the
  prompt of the synthetic suite's caption mapping."""
  mats = [int(m) for m in room.surface_material[:_NUM_ROOM_FACES]]
  floor = _FLOOR_WORDS.get(mats[3], "a floor")
  walls = sorted({_WALL_WORDS[m] for i, m in enumerate(mats) if i in (0, 1, 5)
                  and m in _WALL_WORDS})
  names = set(room.box_names)
  objects = [w for n, w in _OBJECT_WORDS if n in names]
  return (f"A living room with {floor}, {' and '.join(walls) or 'walls'}, "
          f"{', '.join(objects[:-1])} and {objects[-1]}." if len(objects) > 1 else
          f"A living room with {floor} and {' and '.join(walls) or 'walls'}.")
