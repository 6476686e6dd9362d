"""The room as data: the `Room` arrays, surface numbering, material ids, texture slots.

Units and axes: world coordinates in metres with OpenCV-like axes, x right, y DOWN,
z forward. The floor is the plane y = 0, the ceiling y = -room height, the front wall
z = 0 (behind the default camera) and the back wall z = room depth; side walls at
x = -+width / 2.

A `Room` holds K axis-aligned boxes `box_min / box_max [K,3]` and, per surface (the 6
room faces, then the K boxes), a material id, a linear-RGB palette `[4,3]` and 12
texture parameters; L point lights; and the seeded noise waves used by the textures.
`Builder` accumulates them box by box; `fd_jax.data.synthetic.layout.make_room` builds
a room from a seed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fd_jax.data.synthetic.colour import srgb_to_linear

# Surface indices: room faces 0..5 = left (x min), right (x max), ceiling (y min),
# floor (y max), front (z min), back (z max), i.e. 2 * axis + (max side); box k is 6 + k.
NUM_ROOM_FACES = 6

# Material ids.
(PLASTER, WALLPAPER, FLOOR_WOOD, TILES, CEIL_TILES, FABRIC, WOOD, PAINT,
 PICTURE, LIGHT_PANEL, WINDOW, BOOKS, METAL, RUG, CHECKER, LAMPSHADE) = range(16)
EMISSIVE = (LIGHT_PANEL, WINDOW, LAMPSHADE)

# Texture parameter slots (surface_params[:, i]); unused slots are 0.
P_OFFSET = 0       # 0..2: 3-D offset decorrelating noise between surfaces.
P_STYLE = 3        # material-specific style switch.
P_FRONT = 4        # axis (0, 1, 2) of the face that shows the "front" texture.
P_A, P_B, P_C, P_D, P_E, P_F = range(5, 11)   # free per-material numbers.
P_FLIP = 11        # 1: mirror u on the front face (pictures seen from -x etc.).
NUM_PARAMS = 12
_PARAM_NAMES = dict(style=P_STYLE, front=P_FRONT, a=P_A, b=P_B, c=P_C, d=P_D, e=P_E,
                    f=P_F, flip=P_FLIP)

NUM_NOISE_TAGS = 8   # phase sets in Room.noise_phase (decorrelate the uses of the noise).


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


class Builder:
  """Accumulates boxes and their surfaces for a `Room` (one `rng` draw per surface).

  Colours are sRGB triples (converted to linear), except the first colour of an emissive
  material, a linear radiance; `params` are keyword names of the `P_*` slots.
  """

  def __init__(self, rng):
    self.rng = rng
    self.lo, self.hi, self.names, self.shadow = [], [], [], []
    self.mat, self.cols, self.pars = [], [], []

  def surface(self, material, colors, **params):
    # The first colour of an emissive material is a linear radiance (may exceed 1).
    cols = [np.asarray(c, np.float32) if (i == 0 and material in EMISSIVE)
            else srgb_to_linear(c) for i, c in enumerate(colors)]
    while len(cols) < 4:
      cols.append(cols[-1])
    p = np.zeros(NUM_PARAMS, np.float32)
    p[P_OFFSET:P_OFFSET + 3] = self.rng.uniform(-50, 50, 3)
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
