"""Real spherical harmonics (degree 0..3) in the 3D Gaussian Splatting convention.

  sh    [N, K, 3] coefficients, K = (degree + 1)^2, coefficient-major then channel.
  dirs  [N, 3]    viewing directions (mean - camera centre), need not be unit length.
  colour = max(SH(dir) + 0.5, 0)  (see `sh_to_color`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["eval_sh", "sh_to_color"]

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
      0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def eval_sh(degree: int, sh: jax.Array, dirs: jax.Array) -> jax.Array:
  """Evaluates SH(dir) per Gaussian, [N, 3]; no +0.5 offset, no clamp."""
  _check_coeffs(degree, sh)
  result = C0 * sh[:, 0]
  if degree == 0:
    return result
  # A zero direction (Gaussian at the camera centre) gets a fixed unit direction so
  # the normalisation has finite gradients.
  norm2 = jnp.sum(dirs * dirs, axis=-1, keepdims=True)
  ok = norm2 > 1e-24
  d = jnp.where(ok, dirs, jnp.array([0.0, 0.0, 1.0], dirs.dtype))
  d = d * jax.lax.rsqrt(jnp.where(ok, norm2, 1.0))
  x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
  result = result - C1 * y * sh[:, 1] + C1 * z * sh[:, 2] - C1 * x * sh[:, 3]
  if degree == 1:
    return result
  xx, yy, zz = x * x, y * y, z * z
  xy, yz, xz = x * y, y * z, x * z
  result = (result + C2[0] * xy * sh[:, 4] + C2[1] * yz * sh[:, 5]
            + C2[2] * (2.0 * zz - xx - yy) * sh[:, 6] + C2[3] * xz * sh[:, 7]
            + C2[4] * (xx - yy) * sh[:, 8])
  if degree == 2:
    return result
  return (result + C3[0] * y * (3.0 * xx - yy) * sh[:, 9] + C3[1] * xy * z * sh[:, 10]
          + C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
          + C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
          + C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13] + C3[5] * z * (xx - yy) * sh[:, 14]
          + C3[6] * x * (xx - 3.0 * yy) * sh[:, 15])


def _check_coeffs(degree: int, sh) -> None:
  if not 0 <= degree <= 3:
    raise ValueError(f"SH degree must be in 0..3, got {degree}")
  k = (degree + 1) ** 2
  if sh.ndim != 3 or sh.shape[1] < k or sh.shape[2] != 3:
    raise ValueError(f"SH coefficients of shape {sh.shape} do not fit degree {degree} "
                     f"(need [N, {k}, 3])")


def sh_to_color(degree: int, sh: jax.Array, dirs: jax.Array) -> jax.Array:
  """Colour [N, 3] = max(SH(dir) + 0.5, 0)."""
  return jnp.maximum(eval_sh(degree, sh, dirs) + 0.5, 0.0)
