"""Procedural surface materials: wood, plaster, wallpaper, tiles, fabric, paint, rug, ...

Each material maps the hits of its surfaces (`textures.Hits`, M hits) to
`(albedo [M,3], emission [M,3] or None)` in linear RGB; `MATERIALS` maps every material
id of `room` to its function. Local face coordinates u, v and extents su, sv are in
metres (v runs down on walls); the surface's texture parameters (`room.P_*` slots) pick
periods, styles and grain. The pictures and the window live in `pictures`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from fd_jax.data.synthetic.colour import srgb_to_linear
from fd_jax.data.synthetic.pictures import mat_picture, mat_window
from fd_jax.data.synthetic.room import (BOOKS, CEIL_TILES, CHECKER, FABRIC, FLOOR_WOOD,
                                        LAMPSHADE, LIGHT_PANEL, METAL, NUM_ROOM_FACES, P_A,
                                        P_B, P_C, P_D, P_E, P_F, P_STYLE, PAINT, PICTURE,
                                        PLASTER, RUG, TILES, WALLPAPER, WINDOW, WOOD)
from fd_jax.data.synthetic.textures import (TWO_PI, Hits, atten, cosine_palette, fbm, hash01,
                                            lines, mix, smoothstep)


def _wood_grain(ctx: Hits, along, r1, r2, ring_freq, light, dark, tag=0):
  """Solid wood: growth rings around a log axis parallel to `along`.

  r1, r2 are the coordinates across the grain relative to the log centre (metres).
  """
  q = np.stack([along * 0.6, r1 * 3.0, r2 * 3.0], 1)
  warp = fbm(ctx.room, q, tag)
  rho = np.sqrt(r1 * r1 + r2 * r2) * ring_freq + 1.2 * warp + 0.25 * np.sin(along * 3.1)
  a1 = atten(ring_freq, ctx.fw)
  a2 = atten(2.0 * ring_freq, ctx.fw)
  g = 0.5 + 0.32 * np.cos(TWO_PI * rho) * a1 + 0.18 * np.cos(2 * TWO_PI * rho) * a2
  fibre_f = 160.0
  fib = 1.0 + 0.07 * np.sin(TWO_PI * (r1 * fibre_f + r2 * 37.0 + 3.0 * warp)) * \
      atten(fibre_f, ctx.fw)
  return mix(light, dark, np.clip(g, 0, 1)) * fib[:, None]


def _mat_plaster(ctx: Hits):
  n = fbm(ctx.room, ctx.q(), 1, ctx.fw, scale=1.0)
  return ctx.col(0) * (1.0 + 0.09 * n)[:, None], None


def _mat_wallpaper(ctx: Hits):
  period = np.maximum(ctx.par(P_A), 0.05)
  w = ctx.fw / period
  x = ctx.u / period
  stripe = lines(x, 0.22, w)
  base = mix(ctx.col(0), ctx.col(1), stripe)
  # Small diamonds between the stripes, offset every other row.
  p2 = 0.5 * period
  row = np.floor(ctx.v / p2)
  fu = (ctx.u / p2 + 0.5 * (row % 2) + 0.5) % 1.0 - 0.5
  fv = (ctx.v / p2) % 1.0 - 0.5
  d = np.abs(fu) + np.abs(fv)
  ww = ctx.fw / p2
  diamond = 1.0 - smoothstep(0.16 - ww, 0.16 + ww, d)
  diamond *= 1.0 - stripe
  base = mix(base, ctx.col(2), 0.8 * diamond)
  n = fbm(ctx.room, ctx.q(), 2, ctx.fw, scale=2.0)
  return base * (1.0 + 0.05 * n)[:, None], None


def _tile_albedo(ctx: Hits, u, v, period, grout, c_tile, c_alt, c_grout, salt):
  iu = np.floor(u / period)
  iv = np.floor(v / period)
  r = hash01(iu, iv, None, salt)
  checker = ((iu + iv) % 2).astype(np.float32)
  tile = mix(c_tile, c_alt, checker) * (0.88 + 0.24 * r)[:, None]
  glaze = fbm(ctx.room, ctx.q(), 3, ctx.fw, scale=3.0)
  tile = tile * (1.0 + 0.05 * glaze)[:, None]
  h = 0.5 * grout / period
  w = ctx.fw / period
  gu, gv = lines(u / period, h, w), lines(v / period, h, w)
  g = 1.0 - (1.0 - gu) * (1.0 - gv)
  return mix(tile, c_grout, g)


def _mat_tiles(ctx: Hits):
  period = np.maximum(ctx.par(P_A), 0.05)
  grout = ctx.par(P_B)
  return _tile_albedo(ctx, ctx.u, ctx.v, period, grout, ctx.col(0), ctx.col(1),
                      ctx.col(2), 11), None


def _mat_ceil_tiles(ctx: Hits):
  period = np.maximum(ctx.par(P_A), 0.1)
  h = 0.5 * 0.022 / period
  w = ctx.fw / period
  g = 1.0 - (1.0 - lines(ctx.u / period, h, w)) * (1.0 - lines(ctx.v / period, h, w))
  speck = fbm(ctx.room, ctx.q(), 4, ctx.fw, scale=6.0)
  tile = ctx.col(0) * (1.0 + 0.12 * speck)[:, None]
  return mix(tile, ctx.col(1), g), None


def _weave(ctx: Hits, u, v, period):
  """Plain-weave thread pattern, attenuated below the sampling resolution."""
  f = 1.0 / period
  a = atten(f, ctx.fw)
  su = np.sin(TWO_PI * u * f)
  sv = np.sin(TWO_PI * v * f)
  return 1.0 + 0.18 * su * sv * a * a + 0.06 * (su + sv) * a


def _mat_fabric(ctx: Hits):
  base = ctx.col(0)
  # Plaid of two thin colour bands, 6-10 cm period.
  period = np.maximum(ctx.par(P_A), 0.03)
  w = ctx.fw / period
  band = 0.5 * (lines(ctx.u / period, 0.12, w) + lines(ctx.v / period, 0.12, w))
  col = mix(base, ctx.col(1), 0.55 * band)
  # Cushion seams (dark stitched lines) every P_B metres along u.
  seam = ctx.par(P_B)
  has = seam > 0
  sl = np.where(has, lines(ctx.u / np.maximum(seam, 0.1), 0.008 / np.maximum(seam, 0.1),
                            ctx.fw / np.maximum(seam, 0.1)), 0.0)
  col = col * (1.0 - 0.5 * sl)[:, None]
  n = fbm(ctx.room, ctx.q(), 5, ctx.fw, scale=2.0)
  return col * (_weave(ctx, ctx.u, ctx.v, 0.004) * (1.0 + 0.06 * n))[:, None], None


def _mat_floor_wood(ctx: Hits):
  """Floor boards running along z with staggered ends, gaps and per-board colour."""
  width = np.maximum(ctx.par(P_A), 0.08)
  length = np.maximum(ctx.par(P_B), 0.5)
  x, z = ctx.p[:, 0] - ctx.lo[:, 0], ctx.p[:, 2]
  i = np.floor(x / width)
  off = hash01(i, None, None, 21) * length
  zz = z + off
  j = np.floor(zz / length)
  a = x - i * width
  b = zz - j * length
  r = hash01(i, j, None, 22)
  r2 = hash01(i, j, None, 23)
  # Log centre somewhere below / beside the board so rings show as arcs and stripes.
  c1 = (r2 - 0.5) * 0.3 + 0.5 * width
  depth = 0.05 + 0.3 * hash01(i, j, None, 24)
  grain = _wood_grain(ctx, b + 7.0 * r, a - c1, depth, ctx.par(P_C),
                      ctx.col(0), ctx.col(1), tag=0)
  tint = mix(np.ones_like(grain), ctx.col(2) / np.maximum(ctx.col(0), 1e-3), 0.5 * r2)
  col = grain * (0.75 + 0.45 * r)[:, None] * np.clip(tint, 0.6, 1.6)
  gap_a = lines(x / width, 0.0025 / width, ctx.fw / width)
  gap_b = lines(zz / length, 0.002 / length, ctx.fw / length)
  gap = 1.0 - (1.0 - gap_a) * (1.0 - gap_b)
  return col * (1.0 - 0.75 * gap)[:, None], None


def _mat_wood(ctx: Hits):
  """Solid wood furniture; grain along axis P_A, log centre offset P_B/P_C."""
  ga = ctx.par(P_A).astype(np.int64)
  rest1 = np.array([1, 0, 0])[ga]
  rest2 = np.array([2, 2, 1])[ga]
  m = np.arange(len(ctx))
  p = ctx.p - ctx.lo
  along = p[m, ga]
  r1 = p[m, rest1] + ctx.par(P_B)
  r2 = p[m, rest2] + ctx.par(P_C)
  col = _wood_grain(ctx, along, r1, r2, ctx.par(P_D), ctx.col(0), ctx.col(1),
                    tag=6)
  return col, None


def _mat_paint(ctx: Hits):
  """Painted panel. Style 1: cabinet (drawer + two doors), 2: door (two panels)."""
  col = ctx.col(0) * (1.0 + 0.03 * fbm(ctx.room, ctx.q(), 7, ctx.fw, scale=2.0))[:, None]
  style = ctx.par(P_STYLE)
  front = ctx.front() & (style > 0)
  groove = np.zeros(len(ctx), np.float32)
  if front.any():
    c = ctx.sub(front)
    u, v, su, sv, fw = c.u, c.v, c.su, c.sv, c.fw
    hw = 0.003
    cab = c.par(P_STYLE) == 1
    # Cabinet: drawer band at 22 % of the height, doors split at the middle.
    g = np.zeros(len(c), np.float32)
    gv1 = lines((v - 0.22 * sv) / sv, hw / sv, fw / sv)
    gu1 = lines((u - 0.5 * su) / su, hw / su, fw / su) * (v > 0.22 * sv)
    inset = 0.02
    frame = lines((u - inset) / (su - 2 * inset), hw / su, fw / su) + \
        lines((v - inset) / (sv - 2 * inset), hw / sv, fw / sv)
    frame *= (u > inset - 0.01) & (u < su - inset + 0.01) & (v > inset - 0.01) & \
        (v < sv - inset + 0.01)
    g = np.where(cab, np.maximum.reduce([gv1, gu1, frame]), g)
    # Door: two recessed panels (upper and lower), outlines only.
    for v0, v1 in ((0.1, 0.45), (0.55, 0.9)):
      inside_u = (u > 0.2 * su) & (u < 0.8 * su)
      inside_v = (v > v0 * sv) & (v < v1 * sv)
      lu = np.maximum(lines((u - 0.2 * su) / su, hw / su, fw / su),
                      lines((u - 0.8 * su) / su, hw / su, fw / su)) * inside_v
      lv = np.maximum(lines((v - v0 * sv) / sv, hw / sv, fw / sv),
                      lines((v - v1 * sv) / sv, hw / sv, fw / sv)) * inside_u
      g = np.where(~cab, np.maximum(g, np.maximum(lu, lv)), g)
    groove[front] = np.clip(g, 0, 1)
  return col * (1.0 - 0.6 * groove)[:, None], None


def _mat_light_panel(ctx: Hits):
  e = np.minimum.reduce([ctx.u, ctx.su - ctx.u, ctx.v, ctx.sv - ctx.v])
  inner = smoothstep(0.035 - ctx.fw, 0.035 + ctx.fw, e)
  bottom = ctx.axis == 1
  emis = ctx.col(0) * (inner * bottom)[:, None]
  alb = ctx.col(1) * (1.0 - inner * bottom)[:, None]
  return alb, emis


def _mat_books(ctx: Hits):
  """Bookshelf: wood carcass; the front face shows shelves filled with book spines."""
  alb, _ = _mat_wood(ctx)
  front = ctx.front()
  if front.any():
    c = ctx.sub(front)
    u, v, su, sv, fw = c.u, c.v, c.su, c.sv, c.fw
    side = 0.03
    shelf_h = c.par(P_E)
    board = 0.025
    vv = v - side
    k = np.floor(vv / shelf_h)
    lv = vv - k * shelf_h                       # height within the shelf bay, from top.
    bay_h = shelf_h - board
    inside = (u > side) & (u < su - side) & (vv > 0) & (v < sv - side) & (lv < bay_h)
    book_w = 0.035
    uu = u - side + hash01(k, None, None, 31) * book_w
    bi = np.floor(uu / book_w)
    r1 = hash01(bi, k, None, 32)
    r2 = hash01(bi, k, None, 33)
    r3 = hash01(bi, k, None, 34)
    height = bay_h * (0.55 + 0.4 * r2)
    top = bay_h - height
    hue = r1
    pal = srgb_to_linear(cosine_palette(hue, np.zeros_like(hue)))
    pal = pal * (0.35 + 0.6 * r2)[:, None] + 0.04
    label = lines((lv - top - 0.25 * height) / np.maximum(height, 0.05),
                   0.03, fw / np.maximum(height, 0.05))
    pal = mix(pal, np.array([0.8, 0.75, 0.55], np.float32), 0.7 * label)
    gap = lines(uu / book_w, 0.06, fw / book_w)
    pal = pal * (1.0 - 0.7 * gap)[:, None]
    back = c.col(2) * 0.25
    bay_soft = smoothstep(top - fw, top + fw, lv) * (r3 > 0.08)
    bay = mix(back, pal, bay_soft)
    out = alb[front].copy()
    out[inside] = bay[inside]
    alb[front] = out
  return alb, None


def _mat_metal(ctx: Hits):
  n = fbm(ctx.room, ctx.q() * np.array([1.0, 30.0, 1.0], np.float32), 3)
  return ctx.col(0) * (1.0 + 0.08 * n)[:, None], None


def _mat_rug(ctx: Hits):
  """Rug: border bands and a diamond lattice, woven."""
  u, v, su, sv, fw = ctx.u, ctx.v, ctx.su, ctx.sv, ctx.fw
  e = np.minimum.reduce([u, su - u, v, sv - v])
  c0, c1, c2, c3 = ctx.col(0), ctx.col(1), ctx.col(2), ctx.col(3)
  band1 = smoothstep(0.06 - fw, 0.06 + fw, e) - smoothstep(0.14 - fw, 0.14 + fw, e)
  band2 = smoothstep(0.18 - fw, 0.18 + fw, e) - smoothstep(0.2 - fw, 0.2 + fw, e)
  p = 0.25
  du = ((u - 0.5 * su) / p) % 1.0 - 0.5
  dv = ((v - 0.5 * sv) / p) % 1.0 - 0.5
  d = np.abs(du) + np.abs(dv)
  ww = fw / p
  dia = smoothstep(0.3 - ww, 0.3 + ww, d) - smoothstep(0.4 - ww, 0.4 + ww, d)
  core = 1.0 - smoothstep(0.1 - ww, 0.1 + ww, d)
  col = mix(c0, c2, np.clip(dia, 0, 1) * (e > 0.2))
  col = mix(col, c3, core * (e > 0.2))
  col = mix(col, c1, np.clip(band1 + band2, 0, 1))
  return col * _weave(ctx, u, v, 0.005)[:, None], None


def _mat_checker(ctx: Hits):
  period = np.maximum(ctx.par(P_A), 0.02)
  p = (ctx.p - ctx.lo) / period[:, None]
  w = ctx.fw / period
  sq = [lines(p[:, i] * 0.5, 0.25, 0.5 * w) for i in range(3)]
  x = sq[0] * (1 - sq[1]) + sq[1] * (1 - sq[0])
  x = x * (1 - sq[2]) + sq[2] * (1 - x)
  return mix(ctx.col(0), ctx.col(1), x), None


def _mat_lampshade(ctx: Hits):
  stripes = 0.9 + 0.1 * np.sin(TWO_PI * ctx.u / 0.02) * atten(50.0, ctx.fw)
  glow = ctx.col(0) * stripes[:, None] * (ctx.axis != 1)[:, None]
  return ctx.col(1) * (ctx.axis == 1)[:, None], glow


def _mat_wall(ctx: Hits, fn):
  """Material `fn`; on room walls also a painted baseboard and an optional tiled wainscot."""
  alb, _ = fn(ctx)
  wall = (ctx.surf < NUM_ROOM_FACES) & (ctx.axis != 1)
  floor_d = np.where(wall, ctx.hi[:, 1] - ctx.p[:, 1], np.inf)
  wains = ctx.par(P_F)
  m = (wains > 0) & (floor_d < wains)
  if m.any():
    c = ctx.sub(m)
    # Tiles counted from the floor up so the grout aligns with the baseboard.
    alb[m] = _tile_albedo(c, c.u, c.hi[:, 1] - c.p[:, 1], np.full(len(c), 0.15, np.float32),
                          np.full(len(c), 0.004, np.float32), c.col(3),
                          c.col(3) * 0.85, c.col(2) * 0.8, 41)
    top = lines((floor_d[m] - wains[m]) / 0.05, 0.15, c.fw / 0.05)
    alb[m] = mix(alb[m], c.col(2), top)
  bb = floor_d < 0.1
  if bb.any():
    c = ctx.sub(bb)
    edge = lines((floor_d[bb] - 0.085) / 0.05, 0.06, c.fw / 0.05)
    alb[bb] = c.col(2) * (1.0 - 0.35 * edge)[:, None]
  return alb, None


MATERIALS: dict[int, Callable] = {
    PLASTER: lambda c: _mat_wall(c, _mat_plaster),
    WALLPAPER: lambda c: _mat_wall(c, _mat_wallpaper),
    FLOOR_WOOD: _mat_floor_wood,
    TILES: _mat_tiles,
    CEIL_TILES: _mat_ceil_tiles,
    FABRIC: _mat_fabric,
    WOOD: _mat_wood,
    PAINT: _mat_paint,
    PICTURE: mat_picture,
    LIGHT_PANEL: _mat_light_panel,
    WINDOW: mat_window,
    BOOKS: _mat_books,
    METAL: _mat_metal,
    RUG: _mat_rug,
    CHECKER: _mat_checker,
    LAMPSHADE: _mat_lampshade,
}


