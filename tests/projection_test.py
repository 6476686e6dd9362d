"""Tests of fd_jax.splatting.projection: EWA projection against the numpy reference and
the layout of the compositing's attribute table."""

import jax.numpy as jnp
import numpy as np
import reference_rasterizer as ref
from rasterizer_test import random_scene

from fd_jax.splatting import projection

KEYS = ("means", "quats", "scales", "opacities", "viewmat", "K")


def test_projection_matches_reference():
  s = random_scene(8, 50, 40, 30)
  p = projection.project(*(jnp.asarray(s[k], jnp.float32) for k in
                           ("means", "quats", "scales", "opacities", "viewmat", "K")),
                         width=40, height=30)
  r = ref.project_gaussians(s["means"], s["quats"], s["scales"], s["viewmat"], s["K"], 40, 30)
  vis = np.asarray(p.visible) & r["visible"]
  np.testing.assert_allclose(np.asarray(p.mean2d)[vis], r["mean2d"][vis], rtol=1e-5, atol=1e-4)
  np.testing.assert_allclose(np.asarray(p.conic)[vis], r["conic"][vis], rtol=1e-4, atol=1e-6)
  np.testing.assert_allclose(np.asarray(p.depth), r["depth"], rtol=1e-6)
  # Our box is opacity-aware and so never larger than the reference's 3.33-sigma one.
  assert np.all(~np.asarray(p.visible) | r["visible"])


def test_attribute_table_rows_and_the_empty_slot():
  s = random_scene(8, 50, 40, 30)
  s["means"][:5, 2] = -1.0  # behind the camera: culled
  p = projection.project(*(jnp.asarray(s[k], jnp.float32) for k in KEYS), width=40, height=30)
  rgb = jnp.asarray(s["colors"], jnp.float32)
  opacities = jnp.asarray(s["opacities"], jnp.float32)
  table = np.asarray(projection.attribute_table(p, opacities, rgb))
  assert table.shape == (51, projection.NUM_ATTRS)
  np.testing.assert_array_equal(table[:50, 0:2], np.asarray(p.mean2d))
  np.testing.assert_array_equal(table[:50, 2:5], np.asarray(p.conic))
  visible = np.asarray(p.visible)
  assert not visible[:5].any() and visible[5:].any()
  np.testing.assert_array_equal(table[:50, 5], np.where(visible, s["opacities"].astype(
      np.float32), 0.0))  # culled Gaussians composite nothing
  np.testing.assert_array_equal(table[:50, 6:9], np.asarray(rgb))
  np.testing.assert_array_equal(table[:50, 9], np.asarray(p.depth))
  np.testing.assert_array_equal(table[50], 0.0)  # row N: the empty slot
