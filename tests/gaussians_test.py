"""Tests for fd_jax.splatting.gaussians: scene construction, capacity handling, quaternion maths."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_rasterizer as ref
from scipy.spatial.transform import Rotation

from fd_jax.splatting import gaussians as gs


def _wxyz_to_xyzw(q):
  return np.concatenate([q[..., 1:], q[..., :1]], -1)


def _xyzw_to_wxyz(q):
  return np.concatenate([q[..., 3:], q[..., :3]], -1)


def _random_scene(n, sh_degree=0, seed=0, valid=None):
  rng = np.random.default_rng(seed)
  k = (sh_degree + 1) ** 2
  f = lambda *shape: rng.standard_normal(shape).astype(np.float32)
  return gs.make_scene(means=f(n, 3), quats=f(n, 4), log_scales=f(n, 3),
                       opacity_logits=f(n), sh=f(n, k, 3), valid=valid,
                       sh_degree=sh_degree)


def _leaves_np(scene):
  return [np.asarray(x) for x in jax.tree_util.tree_leaves(scene)]


def _assert_scene_rows_equal(got, got_rows, want, want_rows):
  for a, b in zip(_leaves_np(got), _leaves_np(want)):
    np.testing.assert_array_equal(a[got_rows], b[want_rows])


# --- construction -------------------------------------------------------------------


def test_num_sh_coeffs():
  """K = (degree + 1)^2 for 0..3; other degrees are rejected."""
  assert [gs.num_sh_coeffs(d) for d in range(4)] == [1, 4, 9, 16]
  for bad in (-1, 4):
    with pytest.raises(ValueError):
      gs.num_sh_coeffs(bad)


def test_rgb_sh_dc_round_trip():
  """rgb_to_sh_dc inverts sh_dc_to_rgb; grey 0.5 is a zero DC coefficient."""
  rgb = np.random.default_rng(0).uniform(0, 1, (50, 3)).astype(np.float32)
  np.testing.assert_allclose(gs.sh_dc_to_rgb(gs.rgb_to_sh_dc(rgb)), rgb, atol=1e-6)
  np.testing.assert_allclose(gs.rgb_to_sh_dc(np.float32(0.5)), 0.0, atol=1e-7)
  np.testing.assert_allclose(gs.sh_dc_to_rgb(np.float32(1.0)), 0.5 + gs.SH_C0, rtol=1e-6)


def test_make_scene_converts_activated_values():
  """colors -> SH DC, opacities -> logits, scales -> log_scales; all recoverable."""
  rng = np.random.default_rng(1)
  n = 20
  colors = rng.uniform(0, 1, (n, 3))
  opac = rng.uniform(0.01, 0.99, n)
  scales = np.exp(rng.uniform(-4, 1, (n, 3)))
  scene = gs.make_scene(means=rng.normal(size=(n, 3)), colors=colors, opacities=opac,
                        scales=scales, sh_degree=2)
  assert scene.sh.shape == (n, 9, 3) and scene.sh.dtype == jnp.float32
  np.testing.assert_allclose(gs.sh_dc_to_rgb(scene.sh[:, 0]), colors, atol=1e-6)
  np.testing.assert_array_equal(scene.sh[:, 1:], 0.0)
  np.testing.assert_allclose(scene.opacities, opac, rtol=1e-5)
  np.testing.assert_allclose(scene.opacity_logits, np.log(opac / (1 - opac)), atol=1e-4)
  np.testing.assert_allclose(scene.log_scales, np.log(scales), rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(scene.scales, scales, rtol=1e-5)
  # Defaults: identity rotations, all valid, every leaf float32 but `valid`.
  np.testing.assert_array_equal(scene.quats, np.tile([1.0, 0, 0, 0], (n, 1)))
  assert scene.valid.dtype == jnp.bool_ and bool(scene.valid.all())
  assert scene.capacity == n and gs.num_valid(scene) == n
  for leaf in (scene.means, scene.quats, scene.log_scales, scene.opacity_logits):
    assert leaf.dtype == jnp.float32


def test_make_scene_defaults():
  """No activated values: opacity 0.5, scale 0.01, zero SH (grey)."""
  scene = gs.make_scene(means=np.zeros((4, 3)), sh_degree=1)
  np.testing.assert_allclose(scene.opacities, 0.5)
  np.testing.assert_allclose(scene.scales, 0.01, rtol=1e-6)
  np.testing.assert_array_equal(scene.sh, np.zeros((4, 4, 3)))


def test_make_scene_extreme_opacities_are_finite():
  """Opacities of exactly 0 and 1 are clipped to finite logits."""
  scene = gs.make_scene(means=np.zeros((2, 3)), opacities=[0.0, 1.0])
  assert np.all(np.isfinite(scene.opacity_logits))
  assert float(scene.opacity_logits[0]) < -10 and float(scene.opacity_logits[1]) > 10


@pytest.mark.parametrize("field,value", [
    ("quats", np.zeros((5, 3))),
    ("log_scales", np.zeros((4, 3))),
    ("opacity_logits", np.zeros((5, 1))),
    ("sh", np.zeros((5, 4, 3))),  # degree-0 scene needs K = 1
    ("valid", np.ones((6,), bool)),
])
def test_make_scene_shape_errors_name_the_field(field, value):
  """A wrongly shaped field raises ValueError that names it."""
  with pytest.raises(ValueError, match=rf"GaussianScene\.{field}\b"):
    gs.make_scene(means=np.zeros((5, 3)), **{field: value})


def test_make_scene_bad_means_and_degree():
  """means must be [N, 3]; the SH degree must be 0..3."""
  with pytest.raises(ValueError, match=r"GaussianScene\.means"):
    gs.make_scene(means=np.zeros((5, 2)))
  with pytest.raises(ValueError):
    gs.make_scene(means=np.zeros((5, 3)), sh_degree=4)


def test_empty_scene():
  """empty_scene: all slots invalid, zero opacity, right shapes."""
  scene = gs.empty_scene(7, sh_degree=3)
  assert scene.capacity == 7 and scene.sh_degree == 3
  assert scene.sh.shape == (7, 16, 3)
  assert gs.num_valid(scene) == 0
  np.testing.assert_array_equal(scene.opacities, np.zeros(7))
  assert gs.empty_scene(0).capacity == 0


def test_opacities_zero_for_invalid_slots():
  """`opacities` is sigmoid(logit) where valid and exactly 0 elsewhere."""
  valid = np.array([True, False, True, False])
  logits = np.array([0.0, 5.0, -1.0, 20.0], np.float32)
  scene = gs.make_scene(means=np.zeros((4, 3)), opacity_logits=logits, valid=valid)
  want = np.where(valid, 1 / (1 + np.exp(-logits)), 0.0)
  np.testing.assert_allclose(scene.opacities, want, rtol=1e-6)
  assert float(scene.opacities[1]) == 0.0 and float(scene.opacities[3]) == 0.0


def test_activated():
  """activated returns unit quaternions, scales and masked opacities."""
  scene = _random_scene(6, sh_degree=1, valid=np.array([1, 0, 1, 1, 0, 1], bool))
  means, quats, scales, opac, sh = gs.activated(scene)
  np.testing.assert_array_equal(means, scene.means)
  np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, rtol=1e-6)
  np.testing.assert_allclose(scales, np.exp(scene.log_scales), rtol=1e-6)
  np.testing.assert_array_equal(opac, scene.opacities)
  np.testing.assert_array_equal(sh, scene.sh)


# --- concatenate / compact / grow ---------------------------------------------------


def test_concatenate():
  """All slots of all scenes are kept, in order."""
  a = _random_scene(3, sh_degree=1, seed=1, valid=np.array([1, 0, 1], bool))
  b = _random_scene(4, sh_degree=1, seed=2)
  c = gs.concatenate([a, b])
  assert c.capacity == 7 and c.sh_degree == 1 and gs.num_valid(c) == 6
  _assert_scene_rows_equal(c, slice(0, 3), a, slice(None))
  _assert_scene_rows_equal(c, slice(3, 7), b, slice(None))


def test_concatenate_errors():
  """SH degree mismatch and an empty list are errors."""
  with pytest.raises(ValueError, match="degree"):
    gs.concatenate([_random_scene(2, 0), _random_scene(2, 1)])
  with pytest.raises(ValueError):
    gs.concatenate([])


def test_compact_moves_valid_to_front_in_order():
  """compact keeps valid Gaussians in their original order, then padding."""
  valid = np.array([0, 1, 0, 0, 1, 1, 0, 1], bool)
  scene = _random_scene(8, sh_degree=2, seed=3, valid=valid)
  keep = np.flatnonzero(valid)

  exact = gs.compact(scene)
  assert exact.capacity == 4 and exact.sh_degree == 2
  _assert_scene_rows_equal(exact, slice(None), scene, keep)

  padded = gs.compact(scene, capacity=10)
  assert padded.capacity == 10 and gs.num_valid(padded) == 4
  _assert_scene_rows_equal(padded, slice(0, 4), scene, keep)
  np.testing.assert_array_equal(padded.valid, [True] * 4 + [False] * 6)
  np.testing.assert_array_equal(padded.opacities[4:], 0.0)
  for leaf in _leaves_np(padded):
    assert leaf.shape[0] == 10


def test_compact_capacity_too_small():
  """Asking for fewer slots than valid Gaussians is an error; equal is fine."""
  scene = _random_scene(5, valid=np.array([1, 1, 0, 1, 0], bool))
  with pytest.raises(ValueError):
    gs.compact(scene, capacity=2)
  assert gs.compact(scene, capacity=3).capacity == 3


def test_grow():
  """grow pads with invalid slots without reordering; shrinking is an error."""
  scene = _random_scene(3, sh_degree=1, valid=np.array([1, 0, 1], bool))
  big = gs.grow(scene, 8)
  assert big.capacity == 8 and big.sh_degree == 1 and gs.num_valid(big) == 2
  _assert_scene_rows_equal(big, slice(0, 3), scene, slice(None))
  assert not bool(big.valid[3:].any())
  assert gs.grow(scene, 3).capacity == 3
  with pytest.raises(ValueError):
    gs.grow(scene, 2)


# --- append_into_capacity -----------------------------------------------------------

# One jitted function (and one pair of shapes: capacity 7, new 5, degree 1) for all
# append tests, so it compiles once; the trace counter checks it never retraces.
_APPEND_TRACES = []


@jax.jit
def _append(scene, new):
  _APPEND_TRACES.append(1)
  return gs.append_into_capacity(scene, new)


def _scene7(valid, seed):
  return _random_scene(7, sh_degree=1, seed=seed, valid=np.array(valid, bool))


def _scene5(valid, seed):
  return _random_scene(5, sh_degree=1, seed=seed, valid=np.array(valid, bool))


def test_append_into_capacity_fills_free_slots_in_order():
  """The j-th valid new Gaussian lands in the j-th free slot; the rest is untouched."""
  scene = _scene7([1, 0, 1, 0, 0, 1, 0], seed=4)  # free slots 1, 3, 4, 6
  new = _scene5([0, 1, 1, 0, 1], seed=5)  # valid sources 1, 2, 4
  out = _append(scene, new)
  assert out.capacity == 7 and out.sh_degree == 1 and gs.num_valid(out) == 6
  _assert_scene_rows_equal(out, [1, 3, 4], new, [1, 2, 4])
  _assert_scene_rows_equal(out, [0, 2, 5, 6], scene, [0, 2, 5, 6])
  np.testing.assert_array_equal(out.valid, [1, 1, 1, 1, 1, 1, 0])


def test_append_into_capacity_drops_what_does_not_fit():
  """Only as many new Gaussians as free slots are written, the first ones first."""
  scene = _scene7([1, 0, 1, 0, 1, 1, 1], seed=6)  # free slots 1, 3
  new = _scene5([1, 0, 1, 1, 1], seed=7)
  out = _append(scene, new)
  assert gs.num_valid(out) == 7
  _assert_scene_rows_equal(out, [1, 3], new, [0, 2])
  _assert_scene_rows_equal(out, [0, 2, 4, 5, 6], scene, [0, 2, 4, 5, 6])
  # A full scene is unchanged.
  full = _scene7([1] * 7, seed=8)
  for a, b in zip(_leaves_np(_append(full, new)), _leaves_np(full)):
    np.testing.assert_array_equal(a, b)


def test_append_into_capacity_into_empty_and_from_empty():
  """Appending to an empty scene copies the valid rows; an all-invalid `new` is a no-op."""
  new = _scene5([1, 0, 1, 0, 1], seed=9)
  out = _append(gs.empty_scene(7, sh_degree=1), new)
  _assert_scene_rows_equal(out, [0, 1, 2], new, [0, 2, 4])
  np.testing.assert_array_equal(out.valid, [1, 1, 1, 0, 0, 0, 0])
  base = _scene7([1, 0, 0, 1, 0, 0, 0], seed=10)
  same = _append(base, gs.empty_scene(5, sh_degree=1))
  for a, b in zip(_leaves_np(same), _leaves_np(base)):
    np.testing.assert_array_equal(a, b)


def test_append_into_capacity_degree_mismatch():
  with pytest.raises(ValueError, match="degree"):
    gs.append_into_capacity(gs.empty_scene(3, 0), gs.empty_scene(3, 1))


def test_append_into_capacity_jit_no_retrace():
  """Two chained calls with the same shapes trace (at most) once."""
  scene = _scene7([1, 0, 0, 1, 0, 0, 1], seed=11)  # free slots 1, 2, 4, 5
  new1 = _scene5([1, 1, 1, 0, 0], seed=12)
  new2 = _scene5([0, 1, 0, 0, 0], seed=13)
  out1 = _append(scene, new1)
  n_traces = len(_APPEND_TRACES)
  assert n_traces >= 1
  out2 = _append(out1, new2)
  assert len(_APPEND_TRACES) == n_traces
  assert gs.num_valid(out2) == 7
  _assert_scene_rows_equal(out2, [1, 2, 4], new1, [0, 1, 2])
  _assert_scene_rows_equal(out2, [5], new2, [1])
  _assert_scene_rows_equal(out2, [0, 3, 6], scene, [0, 3, 6])


# --- quaternions --------------------------------------------------------------------


def test_normalize_quats():
  """Unit norm, direction kept, zero quaternion -> identity."""
  q = np.array([[2.0, 0, 0, 0], [1, 2, 3, 4], [0, 0, 0, 0], [0, -1e-3, 0, 0]], np.float32)
  out = np.asarray(gs.normalize_quats(q))
  np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, rtol=1e-6)
  np.testing.assert_allclose(out[1], q[1] / np.linalg.norm(q[1]), rtol=1e-6)
  np.testing.assert_array_equal(out[2], [1, 0, 0, 0])
  np.testing.assert_allclose(out[3], [0, -1, 0, 0], atol=1e-6)


def test_normalize_quats_gradient_finite_at_zero():
  """jax.grad through a zero quaternion is finite (no NaN from 0/0)."""
  w = jnp.arange(8.0).reshape(2, 4)
  loss = lambda q: jnp.sum(gs.quat_to_rotmat(gs.normalize_quats(q))) + jnp.sum(
      gs.normalize_quats(q) * w)
  g = jax.jit(jax.grad(loss))(jnp.array([[0.0, 0, 0, 0], [1, 2, 3, 4]]))
  assert np.all(np.isfinite(g))
  # The non-zero row still gets a real gradient.
  assert np.any(np.asarray(g[1]) != 0)


_rotmat_to_quat_batch = jax.jit(jax.vmap(gs.rotmat_to_quat))
_quat_to_rotmat = jax.jit(gs.quat_to_rotmat)
_quat_multiply = jax.jit(gs.quat_multiply)


def test_quat_to_rotmat_matches_scipy():
  """Rotation matrices agree with scipy (xyzw order) and the numpy reference."""
  q = Rotation.random(200, random_state=0).as_quat()  # xyzw
  c = np.sqrt(0.5)
  q[0] = [0, 0, c, c]  # 90 degrees about +z (xyzw)
  q_wxyz = _xyzw_to_wxyz(q).astype(np.float32)
  got = np.asarray(_quat_to_rotmat(q_wxyz))
  np.testing.assert_allclose(got, Rotation.from_quat(q).as_matrix(), atol=2e-6)
  np.testing.assert_allclose(got, ref.quat_to_rotmat(q_wxyz), atol=2e-6)
  # The 90-degree turn about +z maps x to y.
  np.testing.assert_allclose(got[0] @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-6)


def _rotation_set():
  """Random rotations plus 180-degree turns, near-identity and axis-permutation cases."""
  rng = np.random.default_rng(0)
  rots = [Rotation.random(300, random_state=1).as_matrix()]
  axes = rng.normal(size=(40, 3))
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  axes = np.concatenate([np.eye(3), -np.eye(3), axes, [[1, 1, 0], [0, 1, 1], [1, 1, 1]]])
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  for angle in (np.pi, np.pi - 1e-4, 1e-4, 1e-7, 0.0, np.pi / 2, -np.pi / 2):
    rots.append(Rotation.from_rotvec(axes * angle).as_matrix())
  rots.append(np.eye(3)[None])
  return np.concatenate(rots).astype(np.float32)


def test_rotmat_to_quat_round_trip():
  """quat_to_rotmat(rotmat_to_quat(R)) == R, unit norm, w >= 0; also matches scipy."""
  mats = _rotation_set()
  q = np.asarray(_rotmat_to_quat_batch(mats))
  assert np.all(np.isfinite(q))
  np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
  assert np.all(q[:, 0] >= 0)
  np.testing.assert_allclose(np.asarray(_quat_to_rotmat(q)), mats, atol=1e-5)
  # Same rotation as scipy's quaternion (up to sign).
  q_sp = _xyzw_to_wxyz(Rotation.from_matrix(mats.astype(np.float64)).as_quat())
  dots = np.abs(np.sum(q * q_sp, axis=-1))
  np.testing.assert_allclose(dots, 1.0, atol=1e-5)


def test_rotmat_to_quat_known_values():
  """Identity, 180 degrees about x, 90 degrees about z, 180 degrees about (1, 1, 0)."""
  c = np.sqrt(0.5)
  mats = np.stack([
      np.eye(3),
      np.diag([1.0, -1, -1]),
      [[0, -1, 0], [1, 0, 0], [0, 0, 1]],  # 90 degrees about +z
      [[0, 1, 0], [1, 0, 0], [0, 0, -1]],  # 180 degrees about (1, 1, 0)
  ]).astype(np.float32)
  q = np.asarray(_rotmat_to_quat_batch(mats))
  np.testing.assert_allclose(q[0], [1, 0, 0, 0], atol=1e-7)
  np.testing.assert_allclose(np.abs(q[1]), [0, 1, 0, 0], atol=1e-7)
  np.testing.assert_allclose(q[2], [c, 0, 0, c], atol=1e-6)
  np.testing.assert_allclose(np.abs(q[3]), [0, c, c, 0], atol=1e-6)
  assert q[3, 1] * q[3, 2] > 0


def test_quat_multiply_matches_matrix_product():
  """R(a * b) = R(a) R(b) (b applied first), and identity is neutral."""
  a = _xyzw_to_wxyz(Rotation.random(200, random_state=2).as_quat()).astype(np.float32)
  b = _xyzw_to_wxyz(Rotation.random(200, random_state=3).as_quat()).astype(np.float32)
  ab = np.asarray(_quat_multiply(a, b))
  np.testing.assert_allclose(np.linalg.norm(ab, axis=-1), 1.0, atol=1e-6)
  ra, rb, rab = (np.asarray(_quat_to_rotmat(q)) for q in (a, b, ab))
  np.testing.assert_allclose(rab, ra @ rb, atol=2e-6)
  # Agrees with scipy's composition (scipy's r1 * r2 also applies r2 first).
  sp = (Rotation.from_quat(_wxyz_to_xyzw(a)) * Rotation.from_quat(_wxyz_to_xyzw(b))).as_matrix()
  np.testing.assert_allclose(rab, sp, atol=2e-6)
  ident = np.tile(np.float32([1, 0, 0, 0]), (200, 1))
  np.testing.assert_allclose(_quat_multiply(ident, b), b, atol=1e-7)
  np.testing.assert_allclose(_quat_multiply(a, ident), a, atol=1e-7)


# --- pytree -------------------------------------------------------------------------


def test_pytree_leaves_and_round_trip():
  """Six array leaves; sh_degree is auxiliary data kept by tree_map."""
  scene = _random_scene(3, sh_degree=2)
  leaves, treedef = jax.tree_util.tree_flatten(scene)
  assert len(leaves) == 6
  assert all(isinstance(x, jax.Array) for x in leaves)
  rebuilt = jax.tree_util.tree_unflatten(treedef, leaves)
  assert rebuilt.sh_degree == 2
  doubled = jax.tree_util.tree_map(lambda x: x, scene)
  assert doubled.sh_degree == 2 and isinstance(doubled, gs.GaussianScene)


def test_sh_degree_is_static_under_jit():
  """Different sh_degree (same array shapes) retraces; same degree and shapes does not."""
  traces = []

  @jax.jit
  def f(scene):
    traces.append(scene.sh_degree)
    assert isinstance(scene.sh_degree, int)
    return jnp.sum(scene.sh) * (scene.sh_degree + 1)

  base = _random_scene(4, sh_degree=3, seed=14)
  leaves = [base.means, base.quats, base.log_scales, base.opacity_logits, base.sh,
            base.valid]
  # Same leaves with a different static degree (bypassing make_scene's shape check).
  s3 = gs.GaussianScene(*leaves, sh_degree=3)
  s1 = gs.GaussianScene(*leaves, sh_degree=1)
  total = float(jnp.sum(base.sh))
  np.testing.assert_allclose(f(s3), 4 * total, rtol=1e-5)
  np.testing.assert_allclose(f(_random_scene(4, sh_degree=3, seed=15)),
                             4 * float(jnp.sum(_random_scene(4, 3, seed=15).sh)), rtol=1e-5)
  assert traces == [3]
  np.testing.assert_allclose(f(s1), 2 * total, rtol=1e-5)
  assert traces == [3, 1]
