"""Tests for fd_jax.splatting.ply: 3DGS PLY layout, round trips, foreign files, errors, atomicity."""

from __future__ import annotations

import os
import pathlib

import jax
import numpy as np
import plyfile
import pytest

from fd_jax.splatting import gaussians, ply


def _expected_names(sh_degree: int) -> list[str]:
  n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
  return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
          + [f"f_rest_{i}" for i in range(n_rest)]
          + ["opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"])


def _random_scene(n: int, sh_degree: int, seed: int = 0,
                  valid: np.ndarray | None = None) -> gaussians.GaussianScene:
  rng = np.random.default_rng(seed)
  k = (sh_degree + 1) ** 2
  f32 = lambda *shape: rng.standard_normal(shape).astype(np.float32)
  means = f32(n, 3)
  # Values whose exact float32 bits must survive: extremes, subnormal, -0.
  means[0] = [np.finfo(np.float32).max, np.finfo(np.float32).smallest_subnormal, -0.0]
  means[1] = [np.float32(1) / np.float32(3), np.finfo(np.float32).tiny, -1e-30]
  return gaussians.make_scene(
      means=means, quats=f32(n, 4), log_scales=f32(n, 3), opacity_logits=f32(n),
      sh=f32(n, k, 3), valid=valid, sh_degree=sh_degree)


def _assert_scene_bits_equal(got: gaussians.GaussianScene,
                             want: gaussians.GaussianScene) -> None:
  assert got.sh_degree == want.sh_degree
  got, want = jax.device_get(got), jax.device_get(want)
  for field in ("means", "quats", "log_scales", "opacity_logits", "sh"):
    a = np.asarray(getattr(got, field))
    b = np.asarray(getattr(want, field))
    assert a.dtype == np.float32, field
    assert a.shape == b.shape, field
    # Compare bit patterns so that -0.0 vs 0.0 would be caught.
    np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32), err_msg=field)
  np.testing.assert_array_equal(np.asarray(got.valid), np.asarray(want.valid))


def _write_plyfile(path: pathlib.Path, columns: dict[str, np.ndarray],
                   **kwargs) -> None:
  """Writes one 'vertex' element with the given (name -> 1-D array) columns."""
  n = len(next(iter(columns.values())))
  data = np.empty(n, dtype=[(name, col.dtype) for name, col in columns.items()])
  for name, col in columns.items():
    data[name] = col
  el = plyfile.PlyElement.describe(data, "vertex")
  plyfile.PlyData([el], **kwargs).write(str(path))


def _our_columns(scene: gaussians.GaussianScene) -> dict[str, np.ndarray]:
  """Column name -> float32 values as the 3DGS layout defines them (all slots)."""
  sh = np.asarray(scene.sh)
  k = sh.shape[1]
  cols = {}
  for i, axis in enumerate("xyz"):
    cols[axis] = np.asarray(scene.means)[:, i]
  for c in range(3):
    cols[f"f_dc_{c}"] = sh[:, 0, c]
  for c in range(3):
    for j in range(1, k):
      cols[f"f_rest_{c * (k - 1) + (j - 1)}"] = sh[:, j, c]
  cols["opacity"] = np.asarray(scene.opacity_logits)
  for i in range(3):
    cols[f"scale_{i}"] = np.asarray(scene.log_scales)[:, i]
  for i in range(4):
    cols[f"rot_{i}"] = np.asarray(scene.quats)[:, i]
  return cols


@pytest.mark.parametrize("sh_degree", [0, 1, 3])
def test_round_trip_exact(tmp_path: pathlib.Path, sh_degree: int) -> None:
  scene = _random_scene(8, sh_degree, seed=sh_degree)
  path = tmp_path / "scene.ply"
  ply.write_ply(path, scene)
  _assert_scene_bits_equal(ply.read_ply(path), scene)


@pytest.mark.parametrize("sh_degree", [0, 1, 3])
def test_round_trip_drops_invalid_in_order(tmp_path: pathlib.Path, sh_degree: int) -> None:
  valid = np.array([True, False, True, True, False, False, True, False])
  scene = _random_scene(8, sh_degree, seed=10 + sh_degree, valid=valid)
  path = tmp_path / "scene.ply"
  ply.write_ply(str(path), scene)
  back = ply.read_ply(str(path))
  assert back.capacity == 4
  assert bool(np.all(np.asarray(back.valid)))
  _assert_scene_bits_equal(back, gaussians.compact(scene))
  keep = np.flatnonzero(valid)
  np.testing.assert_array_equal(np.asarray(back.means), np.asarray(scene.means)[keep])


def test_round_trip_no_valid_gaussians(tmp_path: pathlib.Path) -> None:
  scene = _random_scene(3, 1, valid=np.zeros(3, bool))
  path = tmp_path / "empty.ply"
  ply.write_ply(path, scene)
  back = ply.read_ply(path)
  assert back.capacity == 0 and back.sh_degree == 1
  assert plyfile.PlyData.read(str(path))["vertex"].count == 0


def test_layout_read_by_plyfile(tmp_path: pathlib.Path) -> None:
  sh_degree, n = 2, 3
  k = (sh_degree + 1) ** 2
  # sh[i, j, c] = 1000 i + 10 j + c: every coefficient distinct and decodable.
  i, j, c = np.meshgrid(np.arange(n), np.arange(k), np.arange(3), indexing="ij")
  sh = (1000 * i + 10 * j + c).astype(np.float32)
  scales = np.array([[0.5, 0.25, 2.0], [1.0, 3.0, 0.125], [0.01, 0.02, 0.03]], np.float32)
  opacities = np.array([0.9, 0.1, 0.5], np.float32)
  quats = np.array([[0.1, 0.2, 0.3, 0.4], [1.0, 0.0, 0.0, 0.0], [-4.0, 3.0, -2.0, 1.0]],
                   np.float32)
  scene = gaussians.make_scene(means=np.arange(9, dtype=np.float32).reshape(3, 3),
                               quats=quats, scales=scales, opacities=opacities, sh=sh,
                               sh_degree=sh_degree)
  path = tmp_path / "layout.ply"
  ply.write_ply(path, scene)

  with open(path, "rb") as f:
    head = f.read(64)
  assert head.startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")

  data = plyfile.PlyData.read(str(path))
  assert not data.text and data.byte_order == "<"
  assert [el.name for el in data.elements] == ["vertex"]
  vertex = data["vertex"]
  assert vertex.count == n
  assert [p.name for p in vertex.properties] == _expected_names(sh_degree)
  assert len([p for p in vertex.properties if p.name.startswith("f_rest_")]) == 24
  assert all(vertex.data.dtype[name] == np.dtype("<f4") for name in vertex.data.dtype.names)

  for axis in ("nx", "ny", "nz"):
    np.testing.assert_array_equal(vertex[axis], 0.0)
  np.testing.assert_array_equal(vertex["x"], [0, 3, 6])
  # rot_0..3 are w, x, y, z (not xyzw).
  for q in range(4):
    np.testing.assert_array_equal(vertex[f"rot_{q}"], quats[:, q])
  assert vertex["rot_0"][0] == np.float32(0.1) and vertex["rot_3"][0] == np.float32(0.4)
  # Opacity is stored as the logit, scales as the log.
  np.testing.assert_array_equal(vertex["opacity"], np.asarray(scene.opacity_logits))
  np.testing.assert_allclose(1 / (1 + np.exp(-vertex["opacity"])), opacities, rtol=1e-5)
  for a in range(3):
    np.testing.assert_array_equal(vertex[f"scale_{a}"], np.asarray(scene.log_scales)[:, a])
    np.testing.assert_allclose(vertex[f"scale_{a}"], np.log(scales[:, a]), rtol=1e-6)
  # DC and channel-major rest: f_rest_{c*(K-1) + (j-1)} = sh[:, j, c].
  for ch in range(3):
    np.testing.assert_array_equal(vertex[f"f_dc_{ch}"], sh[:, 0, ch])
  for ch in range(3):
    for jj in range(1, k):
      np.testing.assert_array_equal(
          vertex[f"f_rest_{ch * (k - 1) + (jj - 1)}"], 1000 * np.arange(n) + 10 * jj + ch)
  # Spot checks (K - 1 = 8): f_rest_7 is the last red coefficient (j = 8), f_rest_8 the
  # first green one and f_rest_16 the first blue one.
  assert vertex["f_rest_7"][1] == 1000 + 80 + 0
  assert vertex["f_rest_8"][1] == 1000 + 10 + 1
  assert vertex["f_rest_16"][1] == 1000 + 10 + 2
  assert vertex["f_rest_23"][2] == 2000 + 80 + 2


def test_read_foreign_file_any_order_extra_props(tmp_path: pathlib.Path) -> None:
  scene = _random_scene(5, 1, seed=3)
  cols = _our_columns(scene)
  names = list(cols)
  rng = np.random.default_rng(7)
  order = [names[i] for i in rng.permutation(len(names))]
  foreign = {}
  for pos, name in enumerate(order):
    if pos == 2:
      foreign["red"] = np.arange(5, dtype=np.uint8) * 50  # uchar extra.
    if pos == 5:
      foreign["nx"] = np.ones(5, np.float32)
    if name in ("x", "opacity", "f_rest_4"):
      foreign[name] = cols[name].astype(np.float64)  # double, exactly representable.
    else:
      foreign[name] = cols[name]
  foreign["extra_int"] = np.arange(5, dtype=np.int16) - 2
  n = 5
  data = np.empty(n, dtype=[(k, v.dtype) for k, v in foreign.items()])
  for k, v in foreign.items():
    data[k] = v
  # An element before 'vertex' (skipped by size) and a list element after it.
  cams = np.array([(1.0, 2), (3.0, 4)], dtype=[("fov", "f4"), ("id", "i4")])
  faces = np.empty(2, dtype=[("vertex_indices", "O")])
  faces["vertex_indices"] = [np.array([0, 1, 2], np.int32), np.array([2, 3, 4], np.int32)]
  path = tmp_path / "foreign.ply"
  plyfile.PlyData(
      [plyfile.PlyElement.describe(cams, "camera"),
       plyfile.PlyElement.describe(data, "vertex"),
       plyfile.PlyElement.describe(faces, "face")],
      byte_order="<", comments=["written by another tool"],
      obj_info=["some info"]).write(str(path))
  _assert_scene_bits_equal(ply.read_ply(path), scene)


def _assert_one_line_error(path: pathlib.Path, match: str) -> None:
  with pytest.raises(ValueError, match=match) as info:
    ply.read_ply(path)
  message = str(info.value)
  assert str(path) in message
  assert "\n" not in message


def test_error_text_file(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "notes.txt"
  path.write_text("hello world\nthis is not a ply file\n")
  _assert_one_line_error(path, "not a PLY")


def test_error_binary_garbage_without_newline(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "garbage.ply"
  path.write_bytes(bytes(range(256)) * 100)
  _assert_one_line_error(path, "not a PLY")


def test_error_header_without_end(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "cut_header.ply"
  path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
  _assert_one_line_error(path, "end_header")


def test_error_ascii_ply(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "ascii.ply"
  _write_plyfile(path, _our_columns(_random_scene(2, 0)), text=True)
  _assert_one_line_error(path, "ascii")


def test_error_big_endian_ply(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "big.ply"
  _write_plyfile(path, _our_columns(_random_scene(2, 0)), byte_order=">")
  _assert_one_line_error(path, "binary_big_endian")


def test_error_truncated(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "cut.ply"
  ply.write_ply(path, _random_scene(4, 1))
  path.write_bytes(path.read_bytes()[:-10])
  _assert_one_line_error(path, "truncated")


def test_error_missing_opacity(tmp_path: pathlib.Path) -> None:
  cols = _our_columns(_random_scene(2, 0))
  del cols["opacity"]
  path = tmp_path / "no_opacity.ply"
  _write_plyfile(path, cols, byte_order="<")
  _assert_one_line_error(path, "missing required vertex property 'opacity'")


def test_error_bad_f_rest_count(tmp_path: pathlib.Path) -> None:
  cols = _our_columns(_random_scene(2, 1))
  del cols["f_rest_8"], cols["f_rest_7"]
  path = tmp_path / "bad_rest.ply"
  _write_plyfile(path, cols, byte_order="<")
  _assert_one_line_error(path, "7 f_rest_")


def test_error_f_rest_gap(tmp_path: pathlib.Path) -> None:
  cols = _our_columns(_random_scene(2, 1))
  cols["f_rest_12"] = cols.pop("f_rest_3")
  path = tmp_path / "gap.ply"
  _write_plyfile(path, cols, byte_order="<")
  _assert_one_line_error(path, "'f_rest_3'")


def test_atomic_write_replaces_existing(tmp_path: pathlib.Path) -> None:
  path = tmp_path / "scene.ply"
  first, second = _random_scene(4, 0, seed=1), _random_scene(6, 1, seed=2)
  ply.write_ply(path, first)
  ply.write_ply(path, second)
  _assert_scene_bits_equal(ply.read_ply(path), second)
  assert sorted(os.listdir(tmp_path)) == ["scene.ply"]


@pytest.mark.parametrize("failing", ["replace", "fsync"])
def test_atomic_write_failure_keeps_old_file(tmp_path: pathlib.Path,
                                             monkeypatch: pytest.MonkeyPatch,
                                             failing: str) -> None:
  path = tmp_path / "scene.ply"
  ply.write_ply(path, _random_scene(4, 0, seed=1))
  old_bytes = path.read_bytes()

  def boom(*args, **kwargs):
    raise OSError(f"simulated {failing} failure")

  monkeypatch.setattr(os, failing, boom)
  with pytest.raises(OSError, match="simulated"):
    ply.write_ply(path, _random_scene(6, 1, seed=2))
  monkeypatch.undo()
  assert sorted(os.listdir(tmp_path)) == ["scene.ply"]
  assert path.read_bytes() == old_bytes


def test_atomic_write_failure_leaves_no_new_file(tmp_path: pathlib.Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
  def boom(*args, **kwargs):
    raise OSError("simulated replace failure")

  monkeypatch.setattr(os, "replace", boom)
  with pytest.raises(OSError):
    ply.write_ply(tmp_path / "new.ply", _random_scene(2, 0))
  monkeypatch.undo()
  assert os.listdir(tmp_path) == []
