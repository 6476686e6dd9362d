"""Tests for fd_jax.backends.diffusion_inpaint: SD2 / SDXL inpainting from tiny local pipelines.

The numpy helpers run everywhere; the pipeline tests need the [diffusion] extra and
build randomly initialised tiny pipelines (tests/tiny_models.py) in a temp folder.
"""

import json
import logging
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.backends import diffusion_inpaint as di
from fd_jax.backends import torch_device
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXTRA = "needs the [diffusion] extra: pip install -e '.[diffusion]'"
H, W = 72, 128  # the smoke config's render size


def _image(seed=0):
  return np.random.default_rng(seed).uniform(size=(H, W, 3)).astype(np.float32)


def _hole():
  mask = np.zeros((H, W), bool)
  mask[10:50, 90:] = True  # a strip at the right edge, like a yaw to +x
  return mask


# --- numpy helpers (no torch) ---------------------------------------------------------


@pytest.mark.parametrize("h, w, pixels", [(72, 128, 512 * 512), (320, 576, 512 * 512),
                                          (144, 256, 1024 * 1024), (480, 360, 512 * 512),
                                          (72, 128, 1024)])
def test_work_size_keeps_aspect_and_multiples_of_8(h, w, pixels):
  wh, ww = di.work_size(h, w, pixels=pixels, multiple=8)
  assert wh % 8 == 0 and ww % 8 == 0
  assert abs(ww / wh - w / h) < 0.1 * (w / h)  # no squash to a square
  assert abs(wh * ww - pixels) < 0.1 * pixels + 2 * 8 * (wh + ww)


def test_composite_weight_is_one_on_the_hole_and_zero_beyond_the_feather():
  mask = _hole()
  w0 = di.composite_weight(mask, 0)
  np.testing.assert_array_equal(w0, mask.astype(np.float32))
  w = di.composite_weight(mask, 3)
  assert (w[mask] == 1).all()
  band = di.dilate(mask, 2) & ~mask  # within 3 px of the hole
  assert (w[band] > 0).all() and (w[band] < 1).all()
  assert (w[~di.dilate(mask, 4)] == 0).all()


def test_composite_keeps_observed_pixels_bit_exact():
  image, gen, mask = _image(0), _image(1), _hole()
  out = di.composite(image, gen, di.composite_weight(mask, 2))
  far = ~di.dilate(mask, 3)
  np.testing.assert_array_equal(out[far], image[far])
  np.testing.assert_array_equal(out[mask], gen[mask])


def test_missing_extra_is_a_user_error_naming_it(monkeypatch):
  monkeypatch.setitem(sys.modules, "diffusers", None)  # import diffusers -> ImportError
  c = default.get_config("smoke")
  c.inpaint.backend = "sd2_inpaint"
  with pytest.raises(UserError, match=r"inpaint.backend=sd2_inpaint needs the \[diffusion\] "
                                      r"extra.*pip install -e '.\[diffusion\]'"):
    backends.make_backend(backends.INPAINTERS, "inpaint", "sd2_inpaint", c)


# --- tiny pipelines -------------------------------------------------------------------


@pytest.fixture(scope="module")
def models(tmp_path_factory):
  pytest.importorskip("torch", reason=EXTRA)
  pytest.importorskip("diffusers", reason=EXTRA)
  import tiny_models  # pylint: disable=g-import-not-at-top
  root = tmp_path_factory.mktemp("diffusion_models")
  return {"sd2": tiny_models.save_sd2_inpaint(root / "sd2"),
          "sdxl": tiny_models.save_sdxl_inpaint(root / "sdxl"), "root": root}


def _config(path, backend="sd2_inpaint", **inpaint):
  c = default.get_config("smoke")
  c.inpaint.backend = backend
  c.inpaint.model_path = str(path)
  c.inpaint.steps = 2
  c.inpaint.device = "cpu"
  for k, v in inpaint.items():
    setattr(c.inpaint, k, v)
  return c


def _make(path, backend="sd2_inpaint", **inpaint):
  return backends.make_backend(backends.INPAINTERS, "inpaint", backend,
                               _config(path, backend, **inpaint))


class _Recorder:
  """Forwards to the real pipeline, keeping each call's arguments and output size."""

  def __init__(self, pipe):
    self.pipe, self.calls = pipe, []

  def __call__(self, **kwargs):
    out = self.pipe(**kwargs)
    self.calls.append(dict(kwargs, out_shape=out.images[0].shape))
    return out


@pytest.mark.parametrize("backend", ["sd2_inpaint", "sdxl_inpaint"])
def test_shapes_dtype_aspect_and_observed_pixels(models, backend):
  inp = _make(models["sd2" if backend == "sd2_inpaint" else "sdxl"], backend)
  inp.pipe = _Recorder(inp.pipe)
  image, mask = _image(), _hole()
  out = inp(image, mask, prompt="a living room", seed=3)
  assert out.shape == (H, W, 3) and out.dtype == np.float32
  assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
  np.testing.assert_array_equal(out[~mask], image[~mask])  # observed: bit for bit
  assert np.abs(out[mask] - image[mask]).mean() > 0.01  # the hole was repainted
  (call,) = inp.pipe.calls
  wh, ww = call["height"], call["width"]
  assert wh % 8 == 0 and ww % 8 == 0 and ww > wh  # landscape kept, not squashed to a square
  assert abs(ww / wh - W / H) < 0.15 * W / H
  assert call["image"].shape == (1, wh, ww, 3) and call["mask_image"].shape == (1, wh, ww, 1)
  assert call["out_shape"] == (wh, ww, 3)
  # The model mask is the hole grown by mask_dilate_px (4 px here, i.e. ~1.3 working px).
  assert call["mask_image"].mean() > mask.mean()


def test_native_working_area_by_default_and_override(models):
  inp = _make(models["sd2"])
  assert inp.work_pixels == (16 * 2) ** 2  # tiny UNet sample_size 16 x VAE factor 2
  inp = _make(models["sd2"], work_pixels=96 * 54)
  inp.pipe = _Recorder(inp.pipe)
  inp(_image(), _hole(), prompt="a room", seed=0)
  assert (inp.pipe.calls[0]["height"], inp.pipe.calls[0]["width"]) == (56, 96)


@pytest.mark.parametrize("backend", ["sd2_inpaint", "sdxl_inpaint"])
def test_seed_reproducibility(models, backend):
  inp = _make(models["sd2" if backend == "sd2_inpaint" else "sdxl"], backend)
  image, mask = _image(), _hole()
  a = inp(image, mask, prompt="a kitchen", seed=11)
  b = inp(image, mask, prompt="a kitchen", seed=11)
  c = inp(image, mask, prompt="a kitchen", seed=12)
  np.testing.assert_array_equal(a, b)
  assert np.abs(a[mask] - c[mask]).max() > 1e-3


def test_feathered_band_blends_and_far_pixels_stay_exact(models):
  inp = _make(models["sd2"], mask_feather_px=3)
  image, mask = _image(), _hole()
  out = inp(image, mask, prompt="a room", seed=1)
  far = ~di.dilate(mask, 3)
  np.testing.assert_array_equal(out[far], image[far])
  band = di.dilate(mask, 2) & ~mask
  assert np.abs(out[band] - image[band]).max() > 0  # blended near the hole


def test_empty_mask_returns_the_image(models):
  inp = _make(models["sd2"])
  image = _image()
  np.testing.assert_array_equal(inp(image, np.zeros((H, W), bool), prompt="", seed=0), image)


def test_long_prompt_is_truncated_with_a_warning(models, caplog):
  inp = _make(models["sd2"])
  inp.pipe = _Recorder(inp.pipe)
  prompt = "a bright room with " + "wooden chairs and " * 10 + "a red sofa"
  with caplog.at_level(logging.WARNING):
    inp(_image(), _hole(), prompt=prompt, seed=0)
  msgs = [r.getMessage() for r in caplog.records if "keeping" in r.getMessage()]
  assert len(msgs) == 1 and "77" in msgs[0]
  kept = inp.pipe.calls[0]["prompt"]
  assert prompt.startswith(kept[:20]) and len(kept) < len(prompt)
  assert repr(kept) in msgs[0]
  tok = inp.tokenizers[0]
  assert len(tok(kept)["input_ids"]) <= 77  # fits with BOS/EOS: nothing left to cut


def test_short_prompt_is_not_touched(models, caplog):
  inp = _make(models["sd2"])
  with caplog.at_level(logging.WARNING):
    assert di.truncate_prompt("a room", inp.tokenizers, limit=77) == "a room"
  assert not [r for r in caplog.records if "keeping" in r.getMessage()]


def test_errors_for_missing_and_incomplete_folders(models, tmp_path):
  with pytest.raises(UserError, match="--config.inpaint.model_path=DIR is required"):
    _make("")
  with pytest.raises(UserError, match="is not a folder"):
    _make(tmp_path / "nope")
  with pytest.raises(UserError, match="has no model_index.json"):
    _make(tmp_path)
  broken = tmp_path / "broken"
  shutil.copytree(models["sd2"], broken)
  for f in os.listdir(broken / "unet"):
    if f.endswith(".safetensors"):
      os.remove(broken / "unet" / f)
  with pytest.raises(UserError, match="unet has no weights"):
    _make(broken)
  shutil.rmtree(broken / "unet")
  with pytest.raises(UserError, match="unet is not a folder"):
    _make(broken)
  with pytest.raises(UserError, match="use --config.inpaint.backend=sdxl_inpaint"):
    _make(models["sdxl"], "sd2_inpaint")
  with pytest.raises(UserError, match="use --config.inpaint.backend=sd2_inpaint"):
    _make(models["sd2"], "sdxl_inpaint")


def test_fp16_variant_only_folder_is_detected(models, tmp_path):
  variant = tmp_path / "fp16"
  shutil.copytree(models["sd2"], variant)
  for sub in ("unet", "vae", "text_encoder"):
    for f in os.listdir(variant / sub):
      if f.endswith(".safetensors"):
        stem = f[:-len(".safetensors")]
        os.rename(variant / sub / f, variant / sub / f"{stem}.fp16.safetensors")
  assert di.check_diffusers_dir(str(variant), "sd2")["variant"] == "fp16"
  out = _make(variant)(_image(), _hole(), prompt="a room", seed=0)
  assert out.shape == (H, W, 3)


@pytest.mark.parametrize("field, value, match", [
    ("dtype", "float8", "unknown inpaint.dtype"), ("device", "tpu", "unknown inpaint.device"),
    ("strength", 0.0, "strength must be in"), ("steps", 0, "runs no denoising step"),
])
def test_bad_settings(models, field, value, match):
  with pytest.raises(UserError, match=match):
    _make(models["sd2"], **{field: value})


def test_cuda_requested_without_a_gpu(models):
  import torch  # pylint: disable=g-import-not-at-top
  if torch.cuda.is_available():
    pytest.skip("a GPU is present")
  with pytest.raises(UserError, match="no CUDA GPU"):
    _make(models["sd2"], device="cuda")
  assert torch_device.resolve_device("auto", what="inpaint") == "cpu"


def test_four_channel_unet_warns(models, caplog):
  import tiny_models  # pylint: disable=g-import-not-at-top
  path = tiny_models.save_sd2_inpaint(models["root"] / "sd_t2i", in_channels=4)
  with caplog.at_level(logging.WARNING):
    info = di.check_diffusers_dir(path, "sd2")
  assert info["in_channels"] == 4
  assert any("4-channel" in r.getMessage() for r in caplog.records)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["sdxl_inpaint"])  # sd2: tests/real_backends_pipeline_test
def test_end_to_end_smoke_run(models, tmp_path, backend):
  workdir = tmp_path / "run"
  path = models["sd2" if backend == "sd2_inpaint" else "sdxl"]
  cmd = [sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
         f"--config={ROOT}/configs/default.py:smoke", f"--workdir={workdir}",
         f"--config.inpaint.backend={backend}", f"--config.inpaint.model_path={path}",
         "--config.inpaint.steps=2", "--config.inpaint.device=cpu",
         "--config.schedule.angles=(10,)", "--config.output.turntable=False"]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  metrics = json.loads((workdir / "metrics.json").read_text())
  # The view is filled; the tiny random-weight model paints near-black pixels that the
  # optimiser may match by lowering an opacity over the black background (1 of 9216
  # pixels with the current random streams), so "filled" allows a few such pixels.
  assert metrics["angles"]["10"]["coverage_after"] >= 0.999
  assert (workdir / "steps" / "01_+10_inpainted.png").is_file()
  assert json.loads((workdir / "config.json").read_text())["inpaint"]["backend"] == backend
