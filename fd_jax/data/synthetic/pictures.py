"""Image-like surfaces: framed pictures (four canvas styles) and the window's view.

Same contract as `materials`: hits (`textures.Hits`, M of them) in,
`(albedo [M,3], emission [M,3] or None)` linear RGB out. The front face (axis
`params[P_FRONT]`) shows the content, mirrored in u when `P_FLIP` is set; canvas
coordinates s (right) and t (down) are normalised to [0, 1].
"""

from __future__ import annotations

import numpy as np

from fd_jax.data.synthetic.colour import srgb_to_linear
from fd_jax.data.synthetic.room import P_A, P_B, P_C, P_D, P_E, P_F, P_FLIP, P_STYLE
from fd_jax.data.synthetic.textures import (TWO_PI, Hits, atten, cosine_palette, fbm, hash01,
                                            lines, mix, smoothstep)


def _canvas(ctx: Hits, s, t):
  """Picture content at normalised canvas coordinates s (right), t (down) in [0, 1]."""
  style = ctx.par(P_STYLE).astype(np.int64)
  hue = ctx.par(P_A)
  out = np.zeros((len(ctx), 3), np.float32)
  sw = ctx.fw / np.maximum(ctx.su, 0.1)    # filter width in canvas units.
  q = np.stack([s * 0.5 + ctx.par(P_B) * 10, t * 0.5, ctx.par(P_C) * 10], 1)
  # 0: abstract colour field (warped noise through a cosine palette).
  m = style == 0
  if m.any():
    w1 = fbm(ctx.room, q[m], 5, octaves=4)
    w2 = fbm(ctx.room, q[m] + 1.5 * w1[:, None], 6, octaves=5)
    out[m] = srgb_to_linear(cosine_palette(0.6 * w2 + 0.3 * s[m], hue[m]))
  # 1: Mondrian-like grid of coloured rectangles with black bars.
  m = style == 1
  if m.any():
    sm, tm, pm = s[m], t[m], ctx.params[m]
    xs = np.sort(pm[:, [P_B, P_C]] * 0.7 + 0.15, axis=1)
    ys = np.sort(pm[:, [P_D, P_A]] * 0.7 + 0.15, axis=1)
    ci = (sm[:, None] > xs).sum(1)
    cj = (tm[:, None] > ys).sum(1)
    pal = srgb_to_linear(np.array(
        [[0.93, 0.91, 0.86], [0.85, 0.1, 0.1], [0.1, 0.2, 0.7], [0.95, 0.8, 0.1],
         [0.93, 0.91, 0.86]], np.float32))
    k = (hash01(ci, cj, None, 1) * 5).astype(np.int64) % 5
    col = pal[k]
    bar = np.zeros(len(sm), np.float32)
    for c in range(2):
      bar = np.maximum(bar, lines(sm - xs[:, c], 0.012, sw[m]))
      bar = np.maximum(bar, lines(tm - ys[:, c], 0.012, sw[m]))
    out[m] = col * (1.0 - bar)[:, None] + 0.01 * bar[:, None]
  # 2: landscape: sky, sun, mountain ridge, fields with furrows.
  m = style == 2
  if m.any():
    sm, tm, hm = s[m], t[m], hue[m]
    ridge = 0.45 + 0.08 * np.sin(sm * 9.0 + hm * 20) + 0.04 * np.sin(sm * 23.0 + 1.0)
    hill = 0.62 + 0.04 * np.sin(sm * 6.0 + hm * 7)
    sky = mix(np.array([0.25, 0.45, 0.85], np.float32), np.array([0.95, 0.75, 0.55],
                                                                  np.float32), tm / 0.6)
    sun = 1.0 - smoothstep(0.07, 0.08, np.hypot(sm - 0.3 - 0.4 * hm, tm - 0.22))
    sky = mix(sky, np.array([1.0, 0.95, 0.7], np.float32), sun)
    mount = np.array([0.35, 0.35, 0.5], np.float32) * (0.8 + 0.4 * tm)[:, None]
    furrow = 0.85 + 0.15 * np.sin(TWO_PI * (sm * 30 + tm * 80)) * \
        atten(40.0, sw[m])
    field = mix(np.array([0.35, 0.6, 0.2], np.float32), np.array([0.75, 0.65, 0.2],
                                                                   np.float32),
                 (np.sin(sm * 11 + tm * 5) > 0).astype(np.float32)) * furrow[:, None]
    col = np.where((tm < ridge)[:, None], sky, np.where((tm < hill)[:, None], mount, field))
    out[m] = srgb_to_linear(np.clip(col, 0, 1))
  # 3: op-art concentric rings in two colours around an off-centre point.
  m = style == 3
  if m.any():
    sm, tm, hm = s[m], t[m], hue[m]
    r = np.hypot(sm - 0.35 - 0.3 * ctx.par(P_B)[m], (tm - 0.5) * ctx.sv[m] / ctx.su[m])
    f = 14.0
    ring = 0.5 + 0.5 * np.sin(TWO_PI * r * f) * atten(f, sw[m])
    c0 = srgb_to_linear(cosine_palette(np.zeros_like(sm), hm))
    c1 = srgb_to_linear(cosine_palette(np.full_like(sm, 0.5), hm))
    out[m] = mix(c0, c1, ring)
  return out


def mat_picture(ctx: Hits):
  """Framed picture: frame colour on all faces, mat + canvas on the front face."""
  col = ctx.col(0) * (1.0 + 0.05 * fbm(ctx.room, ctx.q(), 6, ctx.fw, scale=4.0))[:, None]
  front = ctx.front()
  if front.any():
    c = ctx.sub(front)
    fb = c.par(P_E)           # frame width (m).
    mat = c.par(P_F)          # mat (passe-partout) width (m).
    u = np.where(c.par(P_FLIP) > 0, c.su - c.u, c.u)
    e = np.minimum.reduce([u, c.su - u, c.v, c.sv - c.v])   # distance to the outer edge.
    inner_lo = fb + mat
    s = (u - inner_lo) / np.maximum(c.su - 2 * inner_lo, 0.05)
    t = (c.v - inner_lo) / np.maximum(c.sv - 2 * inner_lo, 0.05)
    canvas = _canvas(c, np.clip(s, 0, 1), np.clip(t, 0, 1))
    fcol = col[front]
    # Bevel: the frame is lighter near its inner edge, darker near the outer edge.
    bevel = 0.75 + 0.5 * np.clip(e / np.maximum(fb, 1e-3), 0, 1)
    fcol = fcol * bevel[:, None]
    a_mat = smoothstep(fb - c.fw, fb + c.fw, e)
    a_can = smoothstep(inner_lo - c.fw, inner_lo + c.fw, e)
    out = mix(fcol, c.col(1), a_mat)
    out = mix(out, canvas, a_can)
    col[front] = out
  return col, None


def mat_window(ctx: Hits):
  """Window: white frame and mullions around a bright sky with clouds and trees."""
  front = ctx.front()
  alb = ctx.col(1).copy()
  emis = np.zeros_like(alb)
  if front.any():
    c = ctx.sub(front)
    u = np.where(c.par(P_FLIP) > 0, c.su - c.u, c.u)
    v = c.v
    fb = 0.06
    mul = 0.025
    e = np.minimum.reduce([u, c.su - u, v, c.sv - v])
    glass = smoothstep(fb - c.fw, fb + c.fw, e)
    mu = lines((u - 0.5 * c.su) / c.su, mul / c.su, c.fw / c.su)
    mv = lines((v - 0.4 * c.sv) / c.sv, mul / c.sv, c.fw / c.sv)
    glass = glass * (1.0 - mu) * (1.0 - mv)
    t = v / c.sv
    s = u / c.su
    sky = mix(np.array([0.35, 0.55, 1.0], np.float32),
               np.array([0.85, 0.92, 1.0], np.float32), np.clip(t * 1.3, 0, 1))
    q = np.stack([s * 3.0 + c.par(P_A) * 5, t * 6.0, c.par(P_B) * 5], 1)
    cloud = smoothstep(0.1, 0.6, fbm(c.room, q, 7, octaves=6) + 0.3 - t)
    sky = mix(sky, np.array([1.0, 1.0, 1.0], np.float32), cloud)
    tree_h = 0.72 + 0.08 * np.sin(s * 17 + c.par(P_A) * 9) + 0.05 * np.sin(s * 43)
    trees = smoothstep(tree_h - 0.01, tree_h + 0.01, t)
    sky = mix(sky, np.array([0.12, 0.3, 0.1], np.float32), trees)
    emis[front] = sky * c.col(0) * glass[:, None]
    alb[front] = c.col(1) * (1.0 - glass)[:, None]
  return alb, emis


