"""The room layout: `make_room(seed)` places the walls, furniture, pictures and lights.

Every room is a closed box with its floor at y = 0, its front wall at z = 0, centred on
x = 0 (metres, y DOWN; see `room`), so `cameras.default_camera` is inside it and looks
at the back wall. Seed 0 is the fixed demo room; other seeds vary the dimensions, which
wall holds what, the materials, colours and pictures. Colours given here are sRGB
(converted to linear on the way in), except the first colour of an emissive material,
which is a linear radiance. Everything is a pure function of the seed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fd_jax.data.synthetic.colour import hsv
from fd_jax.data.synthetic.room import (BOOKS, CEIL_TILES, CHECKER, FABRIC, FLOOR_WOOD,
                                        LAMPSHADE, LIGHT_PANEL, METAL, NUM_NOISE_TAGS, PAINT,
                                        PICTURE, PLASTER, RUG, TILES, WALLPAPER, WINDOW, WOOD,
                                        Builder, Room)


def _overlaps(lo, hi, placed, margin):
  for plo, phi in placed:
    if np.all(lo[[0, 2]] < phi[[0, 2]] + margin) and np.all(hi[[0, 2]] > plo[[0, 2]] - margin):
      return True
  return False


# Colours (sRGB; the first colour of an emissive material is a linear radiance) of the
# pieces that look the same in every room; *_COLS are a surface's palette.
_SKIRTING = (0.92, 0.91, 0.88)                            # baseboards (wall colour 2).
_CEILING_COLS = ((0.9, 0.9, 0.88), (0.75, 0.75, 0.76))    # ceiling, its tile grout.
_FLOOR_GROUT = (0.5, 0.5, 0.48)
_WINDOW_COLS = ((1.3, 1.3, 1.3), (0.92, 0.92, 0.9))       # sky radiance, frame.
_SILL = (0.93, 0.93, 0.9)
_SHELF_BACK = (0.3, 0.25, 0.2)
_STEEL = (0.75, 0.75, 0.72)                               # cabinet handles.
_BRASS = (0.8, 0.7, 0.4)                                  # door handle.
_VASE_COLS = ((0.9, 0.9, 0.85), (0.1, 0.35, 0.55))
_CABINET_BOX_COLS = ((0.85, 0.3, 0.2), (0.95, 0.9, 0.8))
_CUBE_WHITE = (0.95, 0.93, 0.88)
_CUBE_TOP_COLS = ((0.9, 0.88, 0.8), (0.3, 0.55, 0.6), (0.4, 0.4, 0.4))
_LAMP_METAL = (0.2, 0.2, 0.22)
_SHADE_COLS = ((1.5, 1.1, 0.7), (0.3, 0.25, 0.2))         # glow radiance, top and bottom.
_PANEL_COLS = ((4.0, 3.9, 3.6), (0.8, 0.8, 0.8))          # panel radiance, housing.
_PICTURE_FRAMES = ((0.25, 0.15, 0.08), (0.08, 0.08, 0.08), (0.75, 0.6, 0.3), (0.9, 0.9, 0.88))
_PICTURE_MAT = (0.92, 0.9, 0.85)

_SOFA_DEPTH = 0.9                   # metres from the wall.
_CUBE_SIZES = (0.5, 0.35, 0.3)      # edge (metres) of the crate, then the blocks.
_LAMP_TOP = -1.75                   # y of the lamp pole's top (metres).


class _Demo(NamedTuple):
  """The demo room (seed 0): what it fixes where other seeds draw (sRGB, metres).

  The demo also keeps every optional piece (rug, door, cabinet box, stacked cube).
  """
  wall: tuple = (0.86, 0.82, 0.74)
  wallpaper: tuple = ((0.78, 0.72, 0.58), (0.62, 0.42, 0.36), (0.35, 0.45, 0.38))
  wainscot: tuple = (0.55, 0.7, 0.78)
  side_walls: tuple = (PLASTER, PLASTER)
  back_wall: int = WALLPAPER
  wainscot_side: int = 1              # -1: none, 0 left, 1 right.
  ceiling: int = CEIL_TILES
  floor: int = FLOOR_WOOD
  floor_hue: float = 0.08
  sofa_wall: int = 2                  # 0 left, 1 right, 2 back.
  sofa: tuple = (0.2, 0.33, 0.55)
  sofa_accent: tuple = (0.75, 0.62, 0.3)
  rug: tuple = ((0.6, 0.12, 0.1), (0.85, 0.75, 0.5), (0.12, 0.2, 0.4), (0.9, 0.85, 0.7))
  table_hue: float = 0.07
  cabinet_side: int = 0
  bookshelf_height: float = 2.05
  bookshelf_shelves: int = 5
  cabinet_height: float = 1.8
  cabinet: tuple = (0.55, 0.6, 0.52)
  door: tuple = (0.9, 0.88, 0.84)
  back_pictures: int = 2              # styles 0, 1.
  back_picture_height: float = 0.75
  cubes: int = 2
  cube_xz: tuple = ((-1.6, 3.3), (1.9, 4.6))


_DEMO = _Demo()


class _Layout:
  """State shared by the placement steps of one room.

  The steps run in a fixed order and every draw from `rng` happens in that order, also in
  the demo room (where `vary` scales the draw to 0), so each seed gives one room.
  """

  def __init__(self, seed: int):
    self.rng = np.random.default_rng([seed, 20240611])
    self.demo = seed == 0
    self.jit = 0.0 if self.demo else 1.0
    self.width = 6.0 + self.vary(-0.4, 0.4)
    self.height = 3.0 + self.vary(-0.2, 0.2)
    self.depth = 7.0 + self.vary(-0.4, 0.4)
    self.x0, self.x1 = -self.width / 2, self.width / 2
    self.ceil = -self.height
    self.b = Builder(self.rng)
    self.placed = []   # floor footprints (lo, hi) for overlap tests.

  def vary(self, lo, hi):
    """A uniform draw in [lo, hi); 0 in the demo room (which still draws it)."""
    return self.jit * self.rng.uniform(lo, hi)

  def choice(self, options):
    return options[self.rng.integers(len(options))]

  def chance(self, p):
    """True with probability p; always in the demo room."""
    return self.demo or self.rng.uniform() < p

  def wood_cols(self, h=None, dark=False):
    """Light and dark grain colours of a wood of hue h (drawn when None)."""
    h = self.rng.uniform(0.04, 0.1) if h is None else h
    v = 0.35 if dark else 0.62
    return [hsv(h, 0.5, v), hsv(h - 0.01, 0.7, v * 0.55)]


class _Sofa(NamedTuple):
  wall: int                 # 0 left, 1 right, 2 back.
  centre: float             # along the wall (x on the back wall, z on a side wall).
  along: tuple              # (start, end) along the wall.


def make_room(seed: int = 0) -> Room:
  """Builds the procedural room for `seed` (0 is the default demo room).

  Every room has a floor at y = 0, a front wall at z = 0 and is centred on x = 0, so the
  fixed `default_camera` is inside it and sees the back wall; other seeds vary the
  dimensions, the layout (which side wall holds what), materials, colours and pictures.
  """
  seed = int(seed)
  lay = _Layout(seed)
  _add_room_faces(lay)
  sofa = _add_sofa(lay)
  _add_table(lay, sofa)
  _add_side_walls(lay, sofa)
  _add_back_pictures(lay, sofa)
  lamp_x, lamp_z = _add_floor_lamp(lay)
  _add_cubes(lay)
  # Ceiling light panel (emissive) with the main point light below it.
  ceil, pz = lay.ceil, lay.depth - 1.6
  lay.b.box("light_panel", (-0.6, ceil, pz - 0.3), (0.6, ceil + 0.03, pz + 0.3), LIGHT_PANEL,
            _PANEL_COLS, shadow=False)
  lights = (   # position (metres), linear intensity, casts shadows.
      ((0.0, ceil + 0.12, pz), (9.0, 8.8, 8.2), True),                    # ceiling panel.
      ((lamp_x, _LAMP_TOP - 0.15, lamp_z), (1.6, 1.2, 0.75), True),      # floor lamp.
      ((0.0, ceil + 0.2, 1.8), (3.0, 3.0, 3.0), False))                   # soft fill.

  # Noise waves: kn octaves of random direction, frequencies 0.9 * 1.8^k cycles/m.
  rng = lay.rng
  kn = 10
  dirs = rng.normal(size=(kn, 3))
  dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
  freqs = 0.9 * 1.8 ** np.arange(kn) * rng.uniform(0.9, 1.1, kn)
  amps = 0.62 ** np.arange(kn)
  amps /= amps.sum() * 0.55
  phases = rng.uniform(0, 2 * np.pi, (NUM_NOISE_TAGS, kn))

  b = lay.b
  return Room(
      seed=seed,
      bounds_min=np.array([lay.x0, ceil, 0.0], np.float32),
      bounds_max=np.array([lay.x1, 0.0, lay.depth], np.float32),
      box_min=np.stack(b.lo).astype(np.float32),
      box_max=np.stack(b.hi).astype(np.float32),
      box_names=tuple(b.names),
      box_casts_shadow=np.array(b.shadow, bool),
      surface_material=np.array(b.mat, np.int64),
      surface_colors=np.stack(b.cols).astype(np.float32),
      surface_params=np.stack(b.pars).astype(np.float32),
      light_pos=np.array([list(pos) for pos, _, _ in lights], np.float32),
      light_rgb=np.array([list(rgb) for _, rgb, _ in lights], np.float32),
      light_casts_shadow=np.array([cast for _, _, cast in lights]),
      ambient=np.array([0.16, 0.16, 0.17], np.float32),
      exposure=1.0,
      noise_vecs=(dirs * (2 * np.pi * freqs)[:, None]).astype(np.float32),
      noise_amp=amps.astype(np.float32),
      noise_phase=phases.astype(np.float32),
  )


def _add_room_faces(lay: _Layout):
  """The 6 room faces in surface order: left, right, ceiling, floor, front, back."""
  rng, b, demo = lay.rng, lay.b, lay.demo
  wall_hue = rng.uniform(0, 1)
  wall_col = _DEMO.wall if demo else hsv(wall_hue, rng.uniform(0.05, 0.3),
                                         rng.uniform(0.65, 0.9))
  paper = _DEMO.wallpaper if demo else [
      hsv(wall_hue + 0.5, rng.uniform(0.15, 0.4), rng.uniform(0.6, 0.85)),
      hsv(wall_hue + rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.6)),
      hsv(wall_hue + rng.uniform(0, 1), rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6))]
  wains_col = _DEMO.wainscot if demo else hsv(rng.uniform(0, 1), 0.35, 0.75)
  side_walls = _DEMO.side_walls if demo else [lay.choice([PLASTER, WALLPAPER])
                                              for _ in range(2)]
  back_wall = _DEMO.back_wall if demo else lay.choice([PLASTER, WALLPAPER])
  wainscot_side = _DEMO.wainscot_side if demo else int(rng.integers(-1, 2))
  for side in range(2):
    mat = side_walls[side]
    cols = paper if mat == WALLPAPER else [wall_col, wall_col]
    b.surface(mat, [cols[0], cols[1], _SKIRTING, wains_col], a=rng.uniform(0.12, 0.2),
              f=(rng.uniform(0.9, 1.2) if side == wainscot_side else 0.0))
  ceil_mat = _DEMO.ceiling if demo else lay.choice([PLASTER, CEIL_TILES])
  b.surface(ceil_mat, _CEILING_COLS, a=0.6)
  floor_mat = _DEMO.floor if demo else lay.choice([FLOOR_WOOD, FLOOR_WOOD, TILES])
  if floor_mat == FLOOR_WOOD:
    wood_h = _DEMO.floor_hue if demo else rng.uniform(0.04, 0.12)
    b.surface(FLOOR_WOOD, [hsv(wood_h, 0.45, 0.72), hsv(wood_h - 0.01, 0.65, 0.42),
                           hsv(wood_h + 0.02, 0.5, 0.6)],
              a=rng.uniform(0.13, 0.2), b=rng.uniform(1.2, 2.0), c=rng.uniform(20, 35))
  else:
    tile_h = rng.uniform(0, 1)
    b.surface(TILES, [hsv(tile_h, 0.15, 0.85), hsv(tile_h + 0.05, 0.3, 0.6), _FLOOR_GROUT],
              a=rng.uniform(0.3, 0.5), b=0.006)
  b.surface(PLASTER, [wall_col], f=0.0)                          # front wall
  b.surface(back_wall, [paper[0], paper[1], _SKIRTING, wains_col] if back_wall == WALLPAPER
            else [wall_col, wall_col, _SKIRTING, wains_col], a=rng.uniform(0.12, 0.2),
            f=0.0)


def _add_sofa(lay: _Layout) -> _Sofa:
  """A sofa along the back wall (demo) or a side wall: base, 3 cushions, back, arms, feet."""
  rng, b, demo, sd = lay.rng, lay.b, lay.demo, _SOFA_DEPTH
  depth, x0, x1 = lay.depth, lay.x0, lay.x1
  sofa_wall = _DEMO.sofa_wall if demo else lay.choice([2, 2, 0, 1])
  sofa_len = 2.2 + lay.vary(-0.2, 0.3)
  sofa_col = _DEMO.sofa if demo else hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.7),
                                         rng.uniform(0.3, 0.6))
  sofa_c2 = _DEMO.sofa_accent if demo else hsv(rng.uniform(0, 1), 0.5, 0.7)
  # a: coordinate along the wall, d: distance from it.
  if sofa_wall == 2:
    sc = -0.1 + lay.vary(-0.8, 0.8)
    along = (sc - sofa_len / 2, sc + sofa_len / 2)
    to_xz = lambda a, d: (a, depth - d)
  else:
    sc = depth - 2.6 + lay.vary(-0.8, 0.5)
    along = (sc - sofa_len / 2, sc + sofa_len / 2)
    if sofa_wall == 0:
      to_xz = lambda a, d: (x0 + d, a)
    else:
      to_xz = lambda a, d: (x1 - d, a)

  def sofa_box(name, a0, a1, d0, d1, y0, y1, **kw):
    xa, za = to_xz(a0, d0)
    xb, zb = to_xz(a1, d1)
    b.box(name, (xa, y0, za), (xb, y1, zb), FABRIC, [sofa_col, sofa_c2], a=0.09, **kw)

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
      b.box("sofa_foot", (xa, -0.06, za), (xb, 0.0, zb), WOOD, lay.wood_cols(dark=True),
            a=1, d=30)
  slo = np.minimum(np.array([*to_xz(a0, 0)]), np.array([*to_xz(a1, sd)]))
  shi = np.maximum(np.array([*to_xz(a0, 0)]), np.array([*to_xz(a1, sd)]))
  lay.placed.append((np.array([slo[0], 0, slo[1]]), np.array([shi[0], 0, shi[1]])))
  return _Sofa(sofa_wall, sc, along)


def _add_table(lay: _Layout, sofa: _Sofa):
  """A table on a rug in the middle of the room, with two books and a vase on it."""
  rng, b, demo, sd = lay.rng, lay.b, lay.demo, _SOFA_DEPTH
  tx = 0.2 + lay.vary(-0.9, 0.9)
  tz = 4.3 + lay.vary(-0.6, 0.3)
  tw, tdp = 1.4 + lay.vary(-0.2, 0.2), 0.8 + lay.vary(-0.1, 0.1)
  th = 0.75 + lay.vary(-0.03, 0.03)
  if sofa.wall == 2:
    tz = min(tz, lay.depth - sd - 0.6 - tdp / 2)
  elif sofa.wall == 0:
    tx = max(tx, lay.x0 + sd + 0.6 + tw / 2)
  else:
    tx = min(tx, lay.x1 - sd - 0.6 - tw / 2)
  if lay.chance(0.8):
    rc = _DEMO.rug if demo \
        else [hsv(rng.uniform(0, 1), 0.6, 0.5), hsv(rng.uniform(0, 1), 0.4, 0.8),
              hsv(rng.uniform(0, 1), 0.6, 0.35), hsv(rng.uniform(0, 1), 0.2, 0.85)]
    b.box("rug", (tx - tw / 2 - 0.6, -0.012, tz - tdp / 2 - 0.5),
          (tx + tw / 2 + 0.6, 0.0, tz + tdp / 2 + 0.5), RUG, rc)
  tcol = lay.wood_cols(_DEMO.table_hue if demo else None)
  b.box("table_top", (tx - tw / 2, -th, tz - tdp / 2), (tx + tw / 2, -th + 0.045,
                                                        tz + tdp / 2),
        WOOD, tcol, a=0, b=0.4, c=0.25, d=30)
  for sx in (-1, 1):
    for sz in (-1, 1):
      lx = tx + sx * (tw / 2 - 0.08)
      lz = tz + sz * (tdp / 2 - 0.08)
      b.box("table_leg", (lx - 0.03, -th + 0.045, lz - 0.03), (lx + 0.03, 0.0, lz + 0.03),
            WOOD, tcol, a=1, b=0.2, c=0.3, d=30)
  lay.placed.append((np.array([tx - tw / 2, 0, tz - tdp / 2]),
                     np.array([tx + tw / 2, 0, tz + tdp / 2])))
  b.box("table_book", (tx - 0.45, -th - 0.05, tz - 0.2), (tx - 0.15, -th, tz + 0.02), PAINT,
        [hsv(rng.uniform(0, 1), 0.6, 0.55)])
  b.box("table_book", (tx - 0.42, -th - 0.09, tz - 0.16), (tx - 0.18, -th - 0.05, tz - 0.0),
        PAINT, [hsv(rng.uniform(0, 1), 0.6, 0.6)])
  b.box("table_vase", (tx + 0.25, -th - 0.28, tz - 0.08), (tx + 0.37, -th, tz + 0.04),
        CHECKER, _VASE_COLS, a=0.04)


def _add_side_walls(lay: _Layout, sofa: _Sofa):
  """One side wall holds the cabinet, pictures and a door, the other a window + bookshelf."""
  cab_side = _DEMO.cabinet_side if lay.demo else int(lay.rng.integers(2))
  for side in range(2):
    if side != cab_side:
      _add_window_wall(lay, side, busy=sofa.wall == side)
    else:
      _add_cabinet_wall(lay, side, sofa)


def _add_window_wall(lay: _Layout, side: int, busy: bool):
  """A window, and a bookshelf nearer the back unless the sofa (`busy`) is there."""
  rng, b, demo, depth = lay.rng, lay.b, lay.demo, lay.depth
  wx = lay.x0 if side == 0 else lay.x1
  sgn = 1.0 if side == 0 else -1.0        # direction into the room.
  flip = float(side == 1)
  wz0 = 2.2 + lay.vary(-0.3, 0.3)
  wz1 = wz0 + 1.4 + lay.vary(-0.2, 0.4)
  wy1 = -0.9
  wy0 = max(-2.3, lay.ceil + 0.35)
  b.box("window", (wx, wy0, wz0), (wx + sgn * 0.05, wy1, wz1), WINDOW, _WINDOW_COLS, front=0,
        flip=flip, a=rng.uniform(0, 1), b=rng.uniform(0, 1))
  b.box("window_sill", (wx, wy1, wz0 - 0.1), (wx + sgn * 0.2, wy1 + 0.04, wz1 + 0.1),
        PAINT, [_SILL])
  if busy:
    return
  bw = 1.1 + lay.vary(-0.1, 0.3)
  bh = _DEMO.bookshelf_height if demo else min(rng.uniform(1.5, 2.2), lay.height - 0.5)
  bz = depth - 1.9 + lay.vary(-0.4, 0.3)
  bz = max(bz, wz1 + 0.2 + bw / 2)
  blo = (wx, -bh, bz - bw / 2)
  bhi = (wx + sgn * 0.35, 0.0, bz + bw / 2)
  b.box("bookshelf", blo, bhi, BOOKS, lay.wood_cols(dark=True) + [_SHELF_BACK],
        front=0, a=1, b=0.3, c=0.2, d=30, e=bh / rng.integers(4, 6) if not demo
        else bh / _DEMO.bookshelf_shelves)
  lay.placed.append((np.array([min(blo[0], bhi[0]), 0, blo[2]]),
                     np.array([max(blo[0], bhi[0]), 0, bhi[2]])))


def _add_cabinet_wall(lay: _Layout, side: int, sofa: _Sofa):
  """A cabinet near the back, pictures nearer the front, a door near the front.

  If the sofa stands against this wall, the cabinet goes behind or in front of it (or
  is left out) and one picture hangs above the sofa.
  """
  rng, b, demo, depth = lay.rng, lay.b, lay.demo, lay.depth
  wx = lay.x0 if side == 0 else lay.x1
  sgn = 1.0 if side == 0 else -1.0        # direction into the room.
  flip = float(side == 1)
  busy = sofa.wall == side
  along = sofa.along
  cw = 1.2 + lay.vary(-0.2, 0.2)
  ch = _DEMO.cabinet_height if demo else rng.uniform(0.9, 1.9)
  cz = depth - 1.6 + lay.vary(-0.5, 0.3)
  if busy:
    if along[1] + 0.15 + cw <= depth - 0.05:
      cz = along[1] + 0.15 + cw / 2
    elif along[0] - 0.15 - cw >= 1.75:
      cz = along[0] - 0.15 - cw / 2
    else:
      cz = None
  if cz is not None:
    ccol = _DEMO.cabinet if demo else hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.5),
                                          rng.uniform(0.4, 0.85))
    clo = (wx, -ch, cz - cw / 2)
    chi = (wx + sgn * 0.5, 0.0, cz + cw / 2)
    b.box("cabinet", clo, chi, PAINT, [ccol], style=1, front=0)
    fx = wx + sgn * 0.5
    for dz in (-0.08, 0.08):
      b.box("handle", (fx, -0.62 * ch, cz + dz - 0.015),
            (fx + sgn * 0.03, -0.62 * ch + 0.16, cz + dz + 0.015), METAL, [_STEEL])
    b.box("handle", (fx, -0.89 * ch - 0.015, cz - 0.1),
          (fx + sgn * 0.03, -0.89 * ch + 0.015, cz + 0.1), METAL, [_STEEL])
    lo = np.array([min(clo[0], chi[0]), 0, clo[2]])
    hi = np.array([max(clo[0], chi[0]), 0, chi[2]])
    lay.placed.append((lo, hi))
    if ch < 1.3 or demo:   # something on top (a plant pot or box).
      b.box("cabinet_box", (wx + sgn * 0.1, -ch - 0.3, cz - 0.35),
            (wx + sgn * 0.4, -ch, cz - 0.05), CHECKER, _CABINET_BOX_COLS, a=0.06)
  pic_z = [(1.8, 2.7), (2.9, 3.6)] if not busy else [(sofa.centre - 0.5, sofa.centre + 0.5)]
  for z0, z1 in pic_z:
    z0 += lay.vary(-0.1, 0.1)
    z1 += lay.vary(-0.1, 0.1)
    top = -(1.5 + (z1 - z0) * 0.45)
    bot = top + (z1 - z0) * 0.9
    _picture(lay, (wx, bot, z0), (wx + sgn * 0.035, top, z1), front=0, flip=flip)
  if lay.chance(0.7):
    b.box("door", (wx, -2.05, 0.7), (wx + sgn * 0.04, 0.0, 1.6), PAINT,
          [_DEMO.door if demo else hsv(rng.uniform(0, 1), 0.2, 0.85)], style=2, front=0)
    b.box("handle", (wx + sgn * 0.04, -1.05, 1.45), (wx + sgn * 0.09, -1.0, 1.55),
          METAL, [_BRASS])


def _add_back_pictures(lay: _Layout, sofa: _Sofa):
  """1-3 pictures side by side on the back wall (above the sofa when it is there)."""
  rng, demo, depth = lay.rng, lay.demo, lay.depth
  n_back = _DEMO.back_pictures if demo else int(rng.integers(1, 4))
  span = (-2.0, 2.0) if sofa.wall != 2 else (sofa.along[0] - 0.2, sofa.along[1] + 0.2)
  cuts = np.linspace(span[0], span[1], n_back + 1)
  for i in range(n_back):
    c = 0.5 * (cuts[i] + cuts[i + 1])
    w = min(0.85 * (cuts[i + 1] - cuts[i]), 1.3) * (1.0 + lay.vary(-0.2, 0.0))
    hgt = (_DEMO.back_picture_height if demo else rng.uniform(0.45, 0.95)) * min(1.0, w * 1.2)
    bot = -1.15 - lay.vary(0, 0.3)
    top = bot - hgt
    top = max(top, lay.ceil + 0.35)
    _picture(lay, (c - w / 2, bot, depth - 0.035), (c + w / 2, top, depth), front=2,
             flip=0.0, style=(i if demo else None))


def _picture(lay: _Layout, lo, hi, *, front, flip, style=None):
  """A framed picture on a wall; `front` is the axis of its canvas face."""
  rng = lay.rng
  fc = lay.choice(_PICTURE_FRAMES)
  style = int(rng.integers(4)) if style is None else style
  w = abs(hi[2 if front == 0 else 0] - lo[2 if front == 0 else 0])
  lay.b.box("picture", lo, hi, PICTURE, [fc, _PICTURE_MAT], style=style, front=front,
            flip=flip, a=rng.uniform(0, 1), b=rng.uniform(0, 1), c=rng.uniform(0, 1),
            d=rng.uniform(0, 1), e=rng.uniform(0.03, 0.06),
            f=(rng.uniform(0.03, 0.08) * (w > 0.5)))


def _add_floor_lamp(lay: _Layout):
  """A floor lamp (base, pole, glowing shade) in a free back corner; returns its (x, z)."""
  b, x0, x1 = lay.b, lay.x0, lay.x1
  lamp_z = lay.depth - 0.35
  lamp_x = x1 - 0.35
  for cand in (x1 - 0.35, x0 + 0.35):
    if not _overlaps(np.array([cand - 0.2, 0, lamp_z - 0.2]),
                     np.array([cand + 0.2, 0, lamp_z + 0.2]), lay.placed, 0.05):
      lamp_x = cand
      break
  lamp_top = _LAMP_TOP
  b.box("lamp_base", (lamp_x - 0.15, -0.03, lamp_z - 0.15), (lamp_x + 0.15, 0.0, lamp_z + 0.15),
        METAL, [_LAMP_METAL])
  b.box("lamp_pole", (lamp_x - 0.015, lamp_top + 0.05, lamp_z - 0.015),
        (lamp_x + 0.015, -0.03, lamp_z + 0.015), METAL, [_LAMP_METAL])
  b.box("lamp_shade", (lamp_x - 0.2, lamp_top - 0.35, lamp_z - 0.2),
        (lamp_x + 0.2, lamp_top + 0.05, lamp_z + 0.2), LAMPSHADE, _SHADE_COLS, shadow=False)
  lay.placed.append((np.array([lamp_x - 0.25, 0, lamp_z - 0.25]),
                     np.array([lamp_x + 0.25, 0, lamp_z + 0.25])))
  return lamp_x, lamp_z


def _add_cubes(lay: _Layout):
  """Free-standing cubes: a wooden crate and 1-2 coloured blocks, maybe a tiled box on top.

  Each is placed by rejection sampling against the footprints so far (skipped after 200
  tries).
  """
  rng, b, demo = lay.rng, lay.b, lay.demo
  n_cubes = _DEMO.cubes if demo else int(rng.integers(2, 4))
  cube_specs = []
  for i in range(n_cubes):
    size = _CUBE_SIZES[i] * (1 + lay.vary(-0.2, 0.2))
    for _ in range(200):
      if demo:
        cx, cz = _DEMO.cube_xz[i]
      else:
        cx = rng.uniform(lay.x0 + 0.4, lay.x1 - 0.4)
        cz = rng.uniform(2.3, lay.depth - 0.6)
      lo = np.array([cx - size / 2, 0, cz - size / 2])
      hi = np.array([cx + size / 2, 0, cz + size / 2])
      if demo or not _overlaps(lo, hi, lay.placed, 0.25):
        break
    else:
      continue
    lay.placed.append((lo, hi))
    cube_specs.append((cx, cz, size))
    if i == 0:
      b.box("crate", (cx - size / 2, -size, cz - size / 2), (cx + size / 2, 0.0,
                                                             cz + size / 2),
            WOOD, lay.wood_cols(0.09), a=0, b=0.3, c=0.5, d=28)
    else:
      b.box("cube", (cx - size / 2, -size, cz - size / 2), (cx + size / 2, 0.0, cz + size / 2),
            CHECKER, [hsv(rng.uniform(0, 1), 0.7, 0.8), _CUBE_WHITE],
            a=size / rng.integers(3, 6))
  if cube_specs and lay.chance(0.5):
    cx, cz, size = cube_specs[0]
    s2 = 0.28
    b.box("cube_top", (cx - s2 / 2 + 0.05, -size - s2, cz - s2 / 2 - 0.03),
          (cx + s2 / 2 + 0.05, -size, cz + s2 / 2 - 0.03), TILES, _CUBE_TOP_COLS, a=0.07, b=0.006)
