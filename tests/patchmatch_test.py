"""Tests for fd_jax.backends.patchmatch_inpaint (PyPatchMatch; the [patchmatch] extra)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXTRA = "needs the [patchmatch] extra: pip install -e '.[patchmatch]'"
H, W = 72, 128


def _stripes():
  """Vertical stripes of period 8 with a wide hole: PatchMatch continues the texture."""
  u = np.arange(W)
  row = np.where((u // 4) % 2 == 0, 0.9, 0.1).astype(np.float32)
  image = np.broadcast_to(row[None, :, None], (H, W, 3)).copy()
  mask = np.zeros((H, W), bool)
  mask[16:56, 40:88] = True
  return image, mask


def test_missing_extra_is_a_user_error_naming_it(monkeypatch):
  monkeypatch.setitem(sys.modules, "patchmatch", None)
  c = default.get_config("smoke")
  with pytest.raises(UserError, match=r"inpaint.backend=patchmatch needs the \[patchmatch\]"):
    backends.make_backend(backends.INPAINTERS, "inpaint", "patchmatch", c)


@pytest.fixture(name="inpainter")
def _inpainter():
  pytest.importorskip("patchmatch", reason=EXTRA)
  c = default.get_config("smoke")
  return backends.make_backend(backends.INPAINTERS, "inpaint", "patchmatch", c)


def test_fills_a_wide_hole_with_the_texture_and_keeps_observed_pixels(inpainter):
  image, mask = _stripes()
  junk = image.copy()
  junk[mask] = 0.0  # what a render leaves in the hole
  out = inpainter(junk, mask, prompt="ignored", seed=0)
  assert out.shape == (H, W, 3) and out.dtype == np.float32
  np.testing.assert_array_equal(out[~mask], junk[~mask])
  # The stripes continue: the fill is two-toned like the source, not a smooth blur.
  fill = out[mask][:, 0]
  assert ((fill < 0.3) | (fill > 0.7)).mean() > 0.8
  assert 0.3 < (fill > 0.5).mean() < 0.7
  # And closer to the truth than OpenCV's diffusion fill.
  telea = backends.OpenCVInpainter("telea", 5)(junk, mask)
  err_pm = np.abs(out - image)[mask].mean()
  assert err_pm < np.abs(telea - image)[mask].mean()


def test_seeded(inpainter):
  rng = np.random.default_rng(0)
  image = rng.uniform(size=(H, W, 3)).astype(np.float32)
  mask = np.zeros((H, W), bool)
  mask[:, 96:] = True
  a = inpainter(image, mask, seed=1)
  np.testing.assert_array_equal(a, inpainter(image, mask, seed=1))
  assert np.abs(a - inpainter(image, mask, seed=2)).max() > 0


def test_empty_and_full_masks(inpainter):
  image, _ = _stripes()
  np.testing.assert_array_equal(inpainter(image, np.zeros((H, W), bool), seed=0), image)
  full = inpainter(image, np.ones((H, W), bool), seed=0)
  np.testing.assert_array_equal(full, np.full((H, W, 3), 0.5, np.float32))


def test_bad_patch_size():
  pytest.importorskip("patchmatch", reason=EXTRA)
  c = default.get_config("smoke")
  c.inpaint.patch_size = 0
  with pytest.raises(UserError, match="patch_size must be >= 1"):
    backends.make_backend(backends.INPAINTERS, "inpaint", "patchmatch", c)


@pytest.mark.slow
def test_end_to_end_smoke_run(tmp_path):
  pytest.importorskip("patchmatch", reason=EXTRA)
  workdir = tmp_path / "run"
  cmd = [sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
         f"--config={ROOT}/configs/default.py:smoke", f"--workdir={workdir}",
         "--config.inpaint.backend=patchmatch", "--config.schedule.angles=(10,)",
         "--config.output.turntable=False"]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  metrics = json.loads((workdir / "metrics.json").read_text())
  entry = metrics["angles"]["10"]
  assert entry["coverage_after"] == pytest.approx(1.0) and np.isfinite(entry["psnr"])
