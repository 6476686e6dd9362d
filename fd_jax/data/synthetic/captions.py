"""Captions of the room: one sentence naming its floor, walls and furniture.

The synthetic suite writes them as its caption mapping (the inpainting prompt).
"""

from __future__ import annotations

from fd_jax.data.synthetic.room import (CHECKER, FLOOR_WOOD, NUM_ROOM_FACES, PLASTER, TILES,
                                        WALLPAPER, Room)

_FLOOR_WORDS = {FLOOR_WOOD: "a wooden floor", TILES: "a tiled floor", CHECKER: "a checkered floor"}
_WALL_WORDS = {PLASTER: "plain painted walls", WALLPAPER: "patterned wallpaper"}
_OBJECT_WORDS = (("sofa_base", "a sofa"), ("table_top", "a table with a vase and a book"),
                 ("bookshelf", "a bookshelf"), ("cabinet", "a cabinet"),
                 ("lamp_shade", "a floor lamp"), ("rug", "a rug"), ("picture", "a framed picture"),
                 ("window", "a bright window"), ("door", "a door"), ("crate", "a wooden crate"))


def describe(room: Room) -> str:
  """A one-sentence caption of the room (its floor, walls and furniture), e.g. the
  prompt of the synthetic suite's caption mapping."""
  mats = [int(m) for m in room.surface_material[:NUM_ROOM_FACES]]
  floor = _FLOOR_WORDS.get(mats[3], "a floor")
  walls = sorted({_WALL_WORDS[m] for i, m in enumerate(mats) if i in (0, 1, 5)
                  and m in _WALL_WORDS})
  names = set(room.box_names)
  objects = [w for n, w in _OBJECT_WORDS if n in names]
  return (f"A living room with {floor}, {' and '.join(walls) or 'walls'}, "
          f"{', '.join(objects[:-1])} and {objects[-1]}." if len(objects) > 1 else
          f"A living room with {floor} and {' and '.join(walls) or 'walls'}.")
