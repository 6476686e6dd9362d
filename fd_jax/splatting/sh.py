"""Real spherical harmonics (degree 0..3) in the 3D Gaussian Splatting convention.

  sh    [N, K, 3] coefficients, K = (degree + 1)^2, coefficient-major then channel.
  dirs  [N, 3]    viewing directions (mean - camera centre), need not be unit length.
  colour = max(SH(dir) + 0.5, 0)  (see `sh_to_color`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["sh_basis", "eval_sh", "sh_to_color"]

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
      0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def sh_basis(degree: int, dirs: jax.Array) -> jax.Array:
  """The real SH basis [N, (degree+1)^2] at the normalised `dirs`.

  A zero direction (a Gaussian at the camera centre) gets a fixed unit direction so the
  normalisation has finite gradients."""
  terms = [jnp.full(dirs.shape[:1], C0, dirs.dtype)]
  if degree > 0:
    norm2 = jnp.sum(dirs * dirs, axis=-1, keepdims=True)
    ok = norm2 > 1e-24
    d = jnp.where(ok, dirs, jnp.array([0.0, 0.0, 1.0], dirs.dtype))
    x, y, z = jnp.moveaxis(d * jax.lax.rsqrt(jnp.where(ok, norm2, 1.0)), -1, 0)
    terms += [-C1 * y, C1 * z, -C1 * x]
    if degree > 1:
      xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
      terms += [C2[0] * xy, C2[1] * yz, C2[2] * (2.0 * zz - xx - yy), C2[3] * xz,
                C2[4] * (xx - yy)]
      if degree > 2:
        terms += [C3[0] * y * (3.0 * xx - yy), C3[1] * xy * z, C3[2] * y * (4.0 * zz - xx - yy),
                  C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy), C3[4] * x * (4.0 * zz - xx - yy),
                  C3[5] * z * (xx - yy), C3[6] * x * (xx - 3.0 * yy)]
  return jnp.stack(terms, -1)


def eval_sh(degree: int, sh: jax.Array, dirs: jax.Array) -> jax.Array:
  """Evaluates SH(dir) per Gaussian, [N, 3]; no +0.5 offset, no clamp.

  One broadcast product and sum over the basis, so the coefficients' gradient is a
  single product (no per-coefficient slices: half the time of a term-by-term sum)."""
  check_coeffs(degree, sh)
  k = (degree + 1) ** 2
  return jnp.sum(sh_basis(degree, dirs)[:, :, None] * sh[:, :k], axis=1)


def check_coeffs(degree: int, sh) -> None:
  """Raises ValueError unless 0 <= degree <= 3 and sh is [N, K >= (degree + 1)^2, 3]."""
  if not 0 <= degree <= 3:
    raise ValueError(f"SH degree must be in 0..3, got {degree}")
  k = (degree + 1) ** 2
  if sh.ndim != 3 or sh.shape[1] < k or sh.shape[2] != 3:
    raise ValueError(f"SH coefficients of shape {sh.shape} do not fit degree {degree} "
                     f"(need [N, {k}, 3])")


def sh_to_color(degree: int, sh: jax.Array, dirs: jax.Array) -> jax.Array:
  """Colour [N, 3] = max(SH(dir) + 0.5, 0)."""
  return jnp.maximum(eval_sh(degree, sh, dirs) + 0.5, 0.0)
