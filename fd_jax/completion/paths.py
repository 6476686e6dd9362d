"""Camera paths as named moves: `"backward:0.5:3,turn_left:30:3"` -> camera-to-I0 matrices.

  Conventions (those of `fd_jax.splatting.camera` and `schedule.Pose`):
  * Every matrix is float64 [4, 4], camera-to-I0: the new camera's pose in I0's camera
    frame, OpenCV axes (x right, y down, z forward). Columns of the rotation block are
    the new camera's axes in I0's frame, the last column its centre in metres. The
    world-to-camera viewmat of a step is the inverse.
  * Moves are made in the CURRENT camera's frame, one after the other: each move starts
    where the previous one ended, and a move of `steps` steps splits its amount evenly
    (one matrix per step, the last at the full amount). The path starts at I0 (identity).

  Moves (WorldScore's camera paths plus pitch and orbit); amounts may be negative, which
  reverses the direction:
    forward, backward   metres along the camera's +z / -z
    right, left         metres along the camera's +x / -x
    turn_right          yaw in degrees about the camera's y axis through its centre;
                        positive turns the camera toward +x (new content enters on the
                        right, the project's yaw convention); turn_left is the opposite
    look_up, look_down  pitch in degrees about the camera's x axis; look_up turns the
                        camera toward -y (up in OpenCV axes), look_down toward +y
    orbit               degrees about the vertical (the camera's y axis) through the
                        pivot, the point `pivot_depth` metres ahead on the camera's
                        optical axis when the move starts (e.g. the scene's median
                        depth). Positive moves the camera toward its +x (right) around
                        the pivot while it turns toward -x, so the pivot stays centred
                        at the same distance: `orbit:a` ends at the rotation of
                        `turn_left:a`, its centre at d (sin a, 0, 1 - cos a).

  Spec: a string of comma-separated entries `move:amount:steps`, or a list / tuple of
  such strings (each may hold several entries) and of `(move, amount, steps)` tuples.
  Bad entries are UserErrors naming the entry and the fix.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fd_jax.errors import UserError

__all__ = ["Move", "MOVES", "parse_path", "path_transforms", "move_delta"]

# Move name -> (kind, sign): the sign turns the named direction into the kind's positive
# direction (translate_z: +z, translate_x: +x, yaw: toward +x, pitch: toward -y, orbit:
# the camera moves toward +x).
MOVES = {
    "forward": ("translate_z", 1.0),
    "backward": ("translate_z", -1.0),
    "right": ("translate_x", 1.0),
    "left": ("translate_x", -1.0),
    "turn_right": ("yaw", 1.0),
    "turn_left": ("yaw", -1.0),
    "look_up": ("pitch", 1.0),
    "look_down": ("pitch", -1.0),
    "orbit": ("orbit", 1.0),
}
UNITS = {"translate_z": "metres", "translate_x": "metres", "yaw": "degrees",
         "pitch": "degrees", "orbit": "degrees"}
_EXAMPLE = "e.g. 'backward:0.5:3' (move:amount:steps)"


@dataclasses.dataclass(frozen=True)
class Move:
  """One named move: `amount` in metres or degrees (see MOVES), split into `steps`."""
  name: str
  amount: float
  steps: int

  @property
  def spec(self) -> str:
    """The entry as a spec string, e.g. 'backward:0.5:3' (the amount exact: repr)."""
    amount = repr(float(self.amount))
    return f"{self.name}:{amount[:-2] if amount.endswith('.0') else amount}:{self.steps}"


def _entry_error(what: str, index: int, entry, problem: str) -> UserError:
  return UserError(f"{what} entry {index} {entry!r}: {problem}")


def _number(value, what, index, entry, field) -> float:
  if isinstance(value, bool):
    raise _entry_error(what, index, entry, f"{field} {value!r} is not a number; {_EXAMPLE}")
  try:
    out = float(value)
  except (TypeError, ValueError):
    raise _entry_error(what, index, entry,
                       f"{field} {value!r} is not a number; {_EXAMPLE}") from None
  if not math.isfinite(out):
    raise _entry_error(what, index, entry, f"{field} {value!r} is not finite; give a finite "
                       f"number, {_EXAMPLE}")
  return out


def _move(fields, what: str, index: int, entry) -> Move:
  """A validated Move from the [name, amount, steps] fields of one entry."""
  fields = list(fields)
  name = str(fields[0]).strip() if fields else ""
  if not name:
    raise _entry_error(what, index, entry, f"no move name; {_EXAMPLE}")
  if name not in MOVES:
    raise _entry_error(what, index, entry, f"unknown move {name!r}; use one of "
                       f"{', '.join(MOVES)}")
  unit = UNITS[MOVES[name][0]]
  blank = [k >= len(fields) or (isinstance(fields[k], str) and not fields[k].strip())
           for k in (1, 2)]
  if any(blank):
    missing = " and ".join(w for w, b in zip(("an amount", "a number of steps"), blank) if b)
    raise _entry_error(what, index, entry, f"missing {missing}; write "
                       f"'{name}:AMOUNT:STEPS' (amount in {unit})")
  if len(fields) > 3:
    raise _entry_error(what, index, entry, f"has {len(fields)} fields; write "
                       f"'{name}:AMOUNT:STEPS' (amount in {unit})")
  amount = _number(fields[1], what, index, entry, "amount")
  steps = _number(fields[2], what, index, entry, "steps")
  if not steps.is_integer() or steps < 1:
    raise _entry_error(what, index, entry, f"steps {fields[2]!r} must be a whole number of "
                       "at least 1")
  return Move(name, amount, int(steps))


def parse_path(spec, *, what: str = "camera path") -> list[Move]:
  """The moves of `spec` (a string or a list of strings / (name, amount, steps) tuples).

  `what` names the source in error messages (e.g. "schedule.path"); entries are counted
  from 1 in the order they are written.
  """
  items = [spec] if isinstance(spec, str) else list(spec) if isinstance(
      spec, (list, tuple)) else None
  if items is None:
    raise UserError(f"{what} must be a string or a list of moves, got {type(spec).__name__}; "
                    f"{_EXAMPLE}")
  if isinstance(spec, str) and not spec.strip():
    items = []
  entries = []
  for item in items:
    if isinstance(item, str):
      entries.extend((p.strip(), p.strip().split(":")) for p in item.split(","))
    elif isinstance(item, (list, tuple)):
      entries.append((tuple(item), item))
    else:
      entries.append((item, [item]))
  if not entries:
    raise UserError(f"{what} is empty; give at least one move, {_EXAMPLE}")
  return [_move(fields, what, i, entry) for i, (entry, fields) in enumerate(entries, 1)]


def _rotation(axis: str, angle_deg: float) -> np.ndarray:
  """3x3 rotation by `angle_deg` about the x or y axis (right-handed)."""
  a = math.radians(angle_deg)
  c, s = math.cos(a), math.sin(a)
  if axis == "y":
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
  return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def move_delta(name: str, amount: float, *, pivot_depth: float | None = None) -> np.ndarray:
  """float64 [4, 4]: the camera after `name` by `amount`, in the camera's own frame before it.

  A yaw of +a about y is Ry(a) (its z column (sin a, 0, cos a) points toward +x); a pitch
  look_up of +a is Rx(a) (z column (0, -sin a, cos a), toward -y); an orbit of +a is the
  rotation Ry(-a) about the vertical through (0, 0, pivot_depth).
  """
  kind, sign = MOVES[name]
  value = sign * float(amount)
  out = np.eye(4)
  if kind == "translate_z":
    out[2, 3] = value
  elif kind == "translate_x":
    out[0, 3] = value
  elif kind == "yaw":
    out[:3, :3] = _rotation("y", value)
  elif kind == "pitch":
    out[:3, :3] = _rotation("x", value)
  else:  # orbit: rotate the camera rigidly about the vertical through the pivot
    rot = _rotation("y", -value)
    pivot = np.array([0.0, 0.0, float(pivot_depth)])
    out[:3, :3] = rot
    out[:3, 3] = pivot - rot @ pivot
  return out


def _check_pivot(moves, pivot_depth) -> None:
  if not any(MOVES[m.name][0] == "orbit" for m in moves):
    return
  ok = pivot_depth is not None and not isinstance(pivot_depth, bool)
  try:
    ok = ok and math.isfinite(float(pivot_depth)) and float(pivot_depth) > 0
  except (TypeError, ValueError):
    ok = False
  if not ok:
    raise UserError(f"an orbit needs a positive, finite pivot depth in metres, got "
                    f"{pivot_depth!r}; give the scene's median depth")


def path_transforms(moves, *, pivot_depth: float | None = None,
                    start: np.ndarray | None = None) -> list[np.ndarray]:
  """Camera-to-I0 float64 [4, 4] matrices, one per step of `moves` (Moves or a spec).

  The path starts at `start` (camera-to-I0; default the identity, I0 itself), which is
  not in the output. `pivot_depth` (metres) is needed only when an orbit is present.
  """
  if not (isinstance(moves, (list, tuple)) and all(isinstance(m, Move) for m in moves)):
    moves = parse_path(moves)
  _check_pivot(moves, pivot_depth)
  current = np.eye(4) if start is None else np.array(start, np.float64)
  if current.shape != (4, 4):
    raise ValueError(f"start must be a 4x4 camera-to-I0 matrix, got shape {current.shape}")
  out = []
  for move in moves:
    step = move_delta(move.name, move.amount / move.steps, pivot_depth=pivot_depth)
    origin = current
    for k in range(1, move.steps + 1):
      # Powers of one step, from where the move began: no drift within a move.
      current = origin @ np.linalg.matrix_power(step, k)
      out.append(current)
  return out
