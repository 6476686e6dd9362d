"""Reading and writing Gaussian scenes as 3D Gaussian Splatting PLY files.

Layout written by `write_ply` (the one the original 3DGS code, its SIBR viewer,
SuperSplat and antimatter15/splat read), for N valid Gaussians of SH degree d,
K = (d + 1)^2:

  ply
  format binary_little_endian 1.0
  element vertex N
  property float x, y, z                          means
  property float nx, ny, nz                       normals, always 0
  property float f_dc_0 .. f_dc_2                 sh[:, 0, c] for channel c
  property float f_rest_0 .. f_rest_{3(K-1)-1}    sh[:, k, c] at index c*(K-1) + (k-1)
  property float opacity                          opacity logit (not the sigmoid)
  property float scale_0 .. scale_2               log of the standard deviations
  property float rot_0 .. rot_3                   quaternion w, x, y, z (unnormalised)
  end_header

with one `property float NAME` line per name, in this order. N records of
17 + 3(K-1) little-endian float32 values follow (17 for d = 0, 62 for d = 3).
f_rest is channel-major (the 3DGS layout): all red rest coefficients, then green,
then blue. The f_rest count 3(K-1) is 0, 9, 24 or 45 for degrees 0..3.

`read_ply` parses the header generically: extra elements and properties are
skipped, properties may come in any order and be of any scalar PLY type (float and
double included; values are cast to float32). Only binary little-endian files are
read. Invalid Gaussians are not written, and the scene read back is all valid.
float32 values survive a round trip bit for bit.

Only numpy is used; files are written atomically (temporary file in the same
directory, then `os.replace`).
"""

from __future__ import annotations

import os
import secrets
from typing import BinaryIO, Union

import numpy as np

from fd_jax.splatting.gaussians import GaussianScene, make_scene, num_sh_coeffs

__all__ = [
    "write_ply",
    "read_ply",
]

_PathLike = Union[str, os.PathLike]

# PLY scalar type names (both spellings) -> little-endian numpy type.
_PLY_TYPES = {
    "char": "<i1", "int8": "<i1",
    "uchar": "<u1", "uint8": "<u1",
    "short": "<i2", "int16": "<i2",
    "ushort": "<u2", "uint16": "<u2",
    "int": "<i4", "int32": "<i4",
    "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4",
    "double": "<f8", "float64": "<f8",
}

# Number of f_rest_* properties -> SH degree.
_REST_COUNT_TO_DEGREE = {3 * (num_sh_coeffs(d) - 1): d for d in range(4)}

_MAX_HEADER_LINE = 4096
_MAX_HEADER_LINES = 100_000


def _property_names(sh_degree: int) -> list[str]:
  """Vertex property names in the order `write_ply` writes them."""
  n_rest = 3 * (num_sh_coeffs(sh_degree) - 1)
  return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
          + [f"f_rest_{i}" for i in range(n_rest)]
          + ["opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"])


def _records(scene: GaussianScene) -> np.ndarray:
  """The valid Gaussians as a C-contiguous [M, P] little-endian float32 array."""
  keep = np.asarray(scene.valid, bool)
  means = np.asarray(scene.means, np.float32)[keep]
  quats = np.asarray(scene.quats, np.float32)[keep]
  log_scales = np.asarray(scene.log_scales, np.float32)[keep]
  logits = np.asarray(scene.opacity_logits, np.float32)[keep]
  sh = np.asarray(scene.sh, np.float32)[keep]
  m, k = sh.shape[0], sh.shape[1]
  if k != num_sh_coeffs(scene.sh_degree):
    raise ValueError(f"scene.sh has {k} coefficients, expected "
                     f"{num_sh_coeffs(scene.sh_degree)} for degree {scene.sh_degree}")
  # [M, K-1, 3] -> [M, 3, K-1] -> [M, 3(K-1)]: index c*(K-1) + (k-1).
  rest = np.transpose(sh[:, 1:, :], (0, 2, 1)).reshape(m, 3 * (k - 1))
  columns = [means, np.zeros((m, 3), np.float32), sh[:, 0, :], rest,
             logits[:, None], log_scales, quats]
  return np.ascontiguousarray(np.concatenate(columns, axis=1), dtype="<f4")


def write_ply(path: _PathLike, scene: GaussianScene) -> None:
  """Writes the valid Gaussians of `scene` as a binary 3DGS PLY file (atomically).

  Args:
    path: destination file; replaced if it exists. A temporary file is created
      next to it and renamed over it, so an interrupted write leaves the old file
      (or nothing) in place.
    scene: the scene; invalid slots are dropped, order is preserved.
  """
  path = os.fspath(path)
  records = _records(scene)
  names = _property_names(scene.sh_degree)
  assert records.shape[1] == len(names)
  header = "".join(
      ["ply\n", "format binary_little_endian 1.0\n",
       f"element vertex {records.shape[0]}\n"]
      + [f"property float {name}\n" for name in names]
      + ["end_header\n"]).encode("ascii")

  directory, base = os.path.split(os.path.abspath(path))
  tmp = os.path.join(directory, f".{base}.{secrets.token_hex(6)}.tmp")
  flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
  fd = os.open(tmp, flags, 0o666)  # Mode honours the umask, like open(path, "wb").
  try:
    with os.fdopen(fd, "wb") as f:
      f.write(header)
      f.write(records.data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    try:
      os.unlink(tmp)
    except FileNotFoundError:
      pass
    raise


def _read_header(f: BinaryIO, where: str):
  """Parses the header; returns [(element name, count, [(prop, type or None)])]."""
  def fail(problem: str) -> ValueError:
    return ValueError(f"{where}: {problem}")

  def next_line() -> str:
    raw = f.readline(_MAX_HEADER_LINE)
    if not raw:
      raise fail("truncated PLY header (no end_header)")
    if not raw.endswith(b"\n") and len(raw) >= _MAX_HEADER_LINE:
      raise fail("PLY header line too long")
    try:
      return raw.decode("ascii").strip()
    except UnicodeDecodeError:
      raise fail("PLY header is not ASCII") from None

  first = f.readline(8)
  if first.rstrip(b"\r\n") != b"ply":
    raise fail("not a PLY file (missing 'ply' magic line)")
  fmt = None
  elements = []
  for _ in range(_MAX_HEADER_LINES):
    line = next_line()
    words = line.split()
    if not words or words[0] in ("comment", "obj_info"):
      continue
    key = words[0]
    if key == "end_header":
      break
    if key == "format":
      if len(words) != 3:
        raise fail(f"malformed format line {line!r}")
      fmt = words[1]
      if fmt in ("ascii", "binary_big_endian"):
        raise fail(f"unsupported PLY format {fmt!r} (only binary_little_endian is read)")
      if fmt != "binary_little_endian":
        raise fail(f"unknown PLY format {fmt!r}")
    elif key == "element":
      if len(words) != 3 or not words[2].isdigit():
        raise fail(f"malformed element line {line!r}")
      elements.append((words[1], int(words[2]), []))
    elif key == "property":
      if not elements:
        raise fail(f"property before any element: {line!r}")
      props = elements[-1][2]
      if len(words) == 5 and words[1] == "list":
        if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
          raise fail(f"unknown type in {line!r}")
        props.append((words[4], None))
      elif len(words) == 3:
        if words[1] not in _PLY_TYPES:
          raise fail(f"unknown property type {words[1]!r} in {line!r}")
        if any(name == words[2] for name, _ in props):
          raise fail(f"duplicate property {words[2]!r} in element {elements[-1][0]!r}")
        props.append((words[2], _PLY_TYPES[words[1]]))
      else:
        raise fail(f"malformed property line {line!r}")
    else:
      raise fail(f"unexpected PLY header line {line!r}")
  else:
    raise fail("PLY header too long (no end_header)")
  if fmt is None:
    raise fail("PLY header has no format line")
  return elements


def read_ply(path: _PathLike) -> GaussianScene:
  """Reads a binary little-endian 3DGS PLY file into an all-valid scene.

  Args:
    path: the file (ours or another tool's).

  Returns:
    The scene; `sh_degree` is inferred from the number of f_rest_* properties.

  Raises:
    ValueError: for a file that is not a PLY, not binary little-endian, lacks a
      required property, is truncated or has an f_rest count other than 0, 9, 24
      or 45. The one-line message names the file and the problem.
  """
  where = os.fspath(path)

  def fail(problem: str) -> ValueError:
    return ValueError(f"{where}: {problem}")

  with open(path, "rb") as f:
    elements = _read_header(f, where)
    vertex = None
    for name, count, props in elements:
      if name == "vertex":
        vertex = (count, props)
        break
      if any(t is None for _, t in props):
        raise fail(f"list property in element {name!r} before 'vertex' is not supported")
      f.seek(count * np.dtype([(p, t) for p, t in props]).itemsize, os.SEEK_CUR)
    if vertex is None:
      raise fail("no 'vertex' element")
    count, props = vertex
    lists = [p for p, t in props if t is None]
    if lists:
      raise fail(f"list property {lists[0]!r} in element 'vertex' is not supported")
    dtype = np.dtype([(p, t) for p, t in props])
    want = count * dtype.itemsize
    buf = f.read(want)
  if len(buf) < want:
    raise fail(f"truncated data: {len(buf)} of {want} bytes of {count} vertices")

  names = {p for p, _ in props}
  n_rest = sum(1 for p in names if p.startswith("f_rest_"))
  if n_rest not in _REST_COUNT_TO_DEGREE:
    raise fail(f"{n_rest} f_rest_* properties, expected 0, 9, 24 or 45 (SH degree 0..3)")
  sh_degree = _REST_COUNT_TO_DEGREE[n_rest]
  required = [name for name in _property_names(sh_degree) if name not in ("nx", "ny", "nz")]
  for name in required:
    if name not in names:
      raise fail(f"missing required vertex property {name!r}")

  data = np.frombuffer(buf, dtype=dtype, count=count)

  def cols(*fields: str) -> np.ndarray:
    out = np.empty((count, len(fields)), np.float32)
    for i, field in enumerate(fields):
      out[:, i] = data[field]
    return out

  k = num_sh_coeffs(sh_degree)
  sh = np.empty((count, k, 3), np.float32)
  sh[:, 0, :] = cols("f_dc_0", "f_dc_1", "f_dc_2")
  rest = cols(*(f"f_rest_{i}" for i in range(n_rest)))
  sh[:, 1:, :] = rest.reshape(count, 3, k - 1).transpose(0, 2, 1)
  return make_scene(
      means=cols("x", "y", "z"),
      quats=cols("rot_0", "rot_1", "rot_2", "rot_3"),
      log_scales=cols("scale_0", "scale_1", "scale_2"),
      opacity_logits=cols("opacity")[:, 0],
      sh=sh,
      sh_degree=sh_degree)
