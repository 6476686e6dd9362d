"""The `patchmatch` inpainter: PatchMatch texture synthesis (PyPatchMatch), no weights.

  image [H, W, 3] float32 in [0, 1]; mask [H, W] bool, True = pixel to INPAINT;
  returns [H, W, 3] float32; pixels where mask is False are returned unchanged.

PatchMatch (Barnes et al., SIGGRAPH 2009) fills holes by copying patches from the known
part of the image, coarse to fine, so wide holes get texture rather than the smeared
gradients of diffusion-based OpenCV inpainting. The PyPatchMatch wheel (the
[patchmatch] extra) ships the compiled solver with OpenCV linked in: nothing to build
and nothing to download. Its randomised search is seeded with the run's seed, so a
run is reproducible. `inpaint.patch_size` is the patch radius (patches of
2 * patch_size + 1 pixels); the prompt is unused. The image is quantised to 8 bits for
the solver; only hole pixels take its output.
"""

from __future__ import annotations

import numpy as np

from fd_jax import backends
from fd_jax.errors import UserError

__all__ = ["PatchMatchInpainter", "make_patchmatch"]


class PatchMatchInpainter:
  """PyPatchMatch behind the `Inpainter` protocol."""

  def __init__(self, patch_size: int):
    import patchmatch  # pylint: disable=g-import-not-at-top
    if not patchmatch.patchmatch_available:
      raise UserError("inpaint.backend=patchmatch: the PyPatchMatch native library did not "
                      "load; reinstall it: pip install --force-reinstall --no-deps "
                      "--no-cache-dir pypatchmatch")
    if int(patch_size) < 1:
      raise UserError(f"inpaint.patch_size must be >= 1, got {patch_size}")
    self._pm = patchmatch
    self.patch_size = int(patch_size)

  def __call__(self, image, mask, *, prompt="", seed=0):
    del prompt
    image, mask = backends.inpaint_arguments(image, mask)
    if not mask.any():
      return image.copy()
    if mask.all():  # nothing to copy from: a neutral grey, like the OpenCV backends
      return np.full(image.shape, 0.5, np.float32)
    u8 = (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    self._pm.set_random_seed(int(seed) % (2**32))
    out = self._pm.inpaint(u8, mask, patch_size=self.patch_size)
    out = out.astype(np.float32) / 255.0
    return np.where(mask[..., None], out, image).astype(np.float32)


def make_patchmatch(config) -> PatchMatchInpainter:
  """The `patchmatch` backend from `config.inpaint`."""
  return PatchMatchInpainter(config.inpaint.patch_size)
