"""The checkpoint converter and numerical agreement with a torch rendering of Flash3D.

The random state dict comes from tests/flash3d_torch_reference.py, whose modules carry the
official names, so its keys and shapes are those of `model_re10k_v2.pth["model"]`.
"""

import importlib.util
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from fd_jax.completion import flash3d, flash3d_checkpoint
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib

torch = pytest.importorskip("torch", reason="needs the [convert] extra: pip install -e '.[convert]'")
import flash3d_torch_reference as ref  # pylint: disable=g-import-not-at-top,wrong-import-position

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = os.path.join(ROOT, "experiments", "convert_flash3d.py")
P = "models.unidepth_extended."


def _load_program():
  """The absl program as a module (once: its flags can only be defined once)."""
  if "convert_flash3d" not in sys.modules:
    spec = importlib.util.spec_from_file_location("convert_flash3d", PROGRAM)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules["convert_flash3d"] = module
  return sys.modules["convert_flash3d"]


@pytest.fixture(scope="module")
def model():
  return ref.randomise_(ref.GaussianPredictor()).eval()


@pytest.fixture(scope="module")
def state_dict(model):
  return {k: v.clone() for k, v in model.state_dict().items()}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, state_dict):
  path = tmp_path_factory.mktemp("ckpt") / "model_re10k_v2.pth"
  optimiser = {"state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.zeros(4)}},
               "param_groups": [{"lr": 1e-4, "params": [0]}]}
  torch.save({"model": state_dict, "version": "1.0", "optimiser": optimiser, "step": 3}, path)
  return str(path)


@pytest.fixture(scope="module")
def converted(checkpoint, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("out") / "flash3d.npz")
  report = _load_program().convert(checkpoint, out)
  params, manifest = flash3d_checkpoint.load_params(out)
  return params, manifest, report


def test_reference_has_the_official_key_names_and_shapes(state_dict):
  shapes = {k: tuple(v.shape) for k, v in state_dict.items()}
  assert shapes[P + "encoder.encoder.conv1.weight"] == (64, 4, 7, 7)
  assert shapes[P + "encoder.encoder.conv1.bias"] == (64,)
  assert shapes[P + "encoder.encoder.layer3.0.downsample.1.running_var"] == (1024,)
  assert shapes[P + "encoder.encoder.layer4.2.conv3.weight"] == (2048, 512, 1, 1)
  assert shapes[P + "encoder.encoder.fc.weight"] == (1000, 2048)
  assert shapes[P + "models.gauss_decoder_1.decoder.1.conv.conv.weight"] == (256, 1280, 3, 3)
  assert shapes[P + "models.gauss_decoder_0.out.weight"] == (23, 32, 1, 1)
  assert shapes[P + "models.depth.decoder.9.conv.conv.weight"] == (16, 16, 3, 3)
  assert shapes[P + "models.depth.decoder.10.conv.weight"] == (1, 16, 3, 3)
  assert shapes["backproject_depth.0.id_coords"] == (2, 320, 448)
  # 332 parameters/statistics + 53 step counters + fc (2) + 3 unprojection buffers.
  assert len(shapes) == 390
  assert set(flash3d_checkpoint.official_names(2)) <= set(shapes)


def test_trainable_count_matches_the_torch_module(model):
  torch_count = sum(p.numel() for n, p in model.named_parameters() if ".fc." not in n)
  assert torch_count == flash3d.num_params(flash3d.init_params(jax.random.PRNGKey(0)))


def test_round_trip_preserves_every_tensor(converted, state_dict):
  params, manifest, report = converted
  flat = flash3d.flatten(params)
  names = flash3d_checkpoint.official_names(2)
  assert len(flat) == len(names) == report["converted"] == 332
  for name, key in names.items():
    want = state_dict[name].numpy()
    got = flat[key]
    if want.ndim == 4:
      got = got.transpose(3, 2, 0, 1)  # HWIO -> OIHW
    np.testing.assert_array_equal(got, want, err_msg=name)
  assert report["unknown_keys"] == [] and report["layers"] == 2
  assert sum(report["ignored"].values()) == 390 - 332
  assert manifest["source"]["checkpoint"] == "model_re10k_v2.pth"
  assert len(manifest["source"]["sha256"]) == 64


def _padded_inputs(seed=0):
  """A 40x72 view, padded like the predictor (pad 4 + 8 to 64x96), for the reference."""
  rng = np.random.default_rng(seed)
  image = rng.uniform(size=(40, 72, 3)).astype(np.float32)
  depth = rng.uniform(1.0, 5.0, size=(40, 72)).astype(np.float32)
  cam = camera_lib.make_camera(fx=55.0, fy=57.0, cx=37.1, cy=19.4, width=72, height=40)
  return image, depth, cam


def test_whole_network_matches_the_torch_reference(converted, model):
  params, _, _ = converted
  image, depth, cam = _padded_inputs()
  scene = flash3d.Flash3DPredictor(params, pad=4)(image, depth, cam)
  # Reference: Flash3D's own padding (T.Pad zeros, replicate depth) and padded intrinsics.
  t_image = torch.nn.functional.pad(torch.from_numpy(image).permute(2, 0, 1)[None], (12,) * 4)
  t_depth = torch.nn.functional.pad(torch.from_numpy(depth)[None, None], (12,) * 4,
                                    mode="replicate")
  K = torch.tensor([[55.0, 0, 37.1 + 12], [0, 57.0, 19.4 + 12], [0, 0, 1]])
  with torch.no_grad():
    out = model(t_image, t_depth, K)
  crop = lambda t: t[..., 12:52, 12:84]  # [L, C, 64, 96] -> the 40x72 pixels
  flat = lambda t: crop(t).permute(0, 2, 3, 1).reshape(-1, t.shape[1]).numpy()  # layer-major
  means = out["means"].view(2, 3, 64, 96)
  tol = lambda want: dict(rtol=1e-4, atol=1e-4 * np.abs(want).max())
  checks = {
      "means": (scene.means, flat(means)),
      "opacity": (scene.opacities, flat(out["gauss_opacity"])[:, 0]),
      "scales": (scene.scales, flat(out["gauss_scaling"])),
      "quats": (scene.quats, flat(out["gauss_rotation"])),
      "sh_dc": (scene.sh[:, 0], flat(out["gauss_features_dc"])),
      "sh_rest": (scene.sh[:, 1:].reshape(-1, 9), flat(out["gauss_features_rest"])),
  }
  for name, (got, want) in checks.items():
    np.testing.assert_allclose(np.asarray(got), want, err_msg=name, **tol(want))
  # The second layer really sits behind the first by the decoded increment.
  inc = flat(out["depth"])[2880:, 0] - flat(out["depth"])[:2880, 0]
  assert (inc > 0).all() and inc.std() > 1e-3


def test_one_encoder_stage_matches_torch(converted, model):
  params, _, _ = converted
  x = np.random.default_rng(1).normal(size=(1, 16, 24, 256)).astype(np.float32)
  stage = model.models["unidepth_extended"].encoder.encoder.layer2
  with torch.no_grad():
    want = stage(torch.from_numpy(x).permute(0, 3, 1, 2)).permute(0, 2, 3, 1).numpy()
  got = np.asarray(jax.jit(flash3d.encoder_stage, static_argnums=2)(
      params["encoder"]["layer2"], x, 2))
  assert got.shape == (1, 8, 12, 512)
  np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())


def test_one_decoder_stage_matches_torch(converted, model):
  params, _, _ = converted
  rng = np.random.default_rng(2)
  x = rng.normal(size=(1, 8, 12, 64)).astype(np.float32)
  skip = rng.normal(size=(1, 16, 24, 64)).astype(np.float32)
  decoder = model.models["unidepth_extended"].models["gauss_decoder_1"]
  to_t = lambda a: torch.from_numpy(a).permute(0, 3, 1, 2)
  with torch.no_grad():
    # unet_level(i=1) concatenates features[0], the pre-BN conv1 skip.
    want = ref.unet_level(decoder.convs, to_t(x), [to_t(skip)], 1)
  want = want.permute(0, 2, 3, 1).numpy()
  got = np.asarray(jax.jit(flash3d.decoder_level, static_argnums=3)(
      params["gauss_1"], x, skip, 1))
  assert got.shape == (1, 16, 24, 32)
  np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * np.abs(want).max())


@pytest.mark.parametrize("case", ["missing", "shape", "unknown", "no_model", "not_found"])
def test_converter_errors_name_the_key(tmp_path, state_dict, case):
  sd = dict(state_dict)
  target = P + "models.gauss_decoder_1.decoder.3.conv.conv.weight"
  if case == "missing":
    del sd[target]
  elif case == "shape":
    sd[target] = torch.zeros(128, 640, 3, 1)
  elif case == "unknown":
    target = P + "models.gauss_decoder_0.extra_head.weight"
    sd[target] = torch.zeros(3)
  path = tmp_path / "ckpt.pth"
  if case != "not_found":
    torch.save({"model": sd} if case != "no_model" else {"state_dict": sd}, path)
  out = tmp_path / "out.npz"
  message = {"missing": target, "shape": target, "unknown": target, "no_model": "'model'",
             "not_found": "not found"}[case]
  with pytest.raises(UserError, match=message.replace(".", r"\.")):
    _load_program().convert(str(path), str(out))
  assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]
  if case == "unknown":  # reported, and converted on request
    report = _load_program().convert(str(path), str(out), allow_unknown=True)
    assert report["unknown_keys"] == [target]
    _, manifest = flash3d_checkpoint.load_params(str(out))
    assert manifest["source"]["unknown_keys"] == [target]


def test_program_prints_the_report_and_exits_2_on_errors(tmp_path, checkpoint):
  out = tmp_path / "p.npz"
  proc = subprocess.run([sys.executable, PROGRAM, f"--checkpoint={checkpoint}",
                         f"--output={out}"], capture_output=True, text=True, cwd=ROOT,
                        timeout=300)
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert "converted 332 tensors (50,571,807 parameters, 2 Gaussians per pixel)" in proc.stdout
  assert "ignored 2 key(s): the ResNet's ImageNet classifier" in proc.stdout
  assert out.is_file()
  proc = subprocess.run([sys.executable, PROGRAM, f"--checkpoint={tmp_path / 'nope.pth'}",
                         f"--output={tmp_path / 'q.npz'}"], capture_output=True, text=True,
                        cwd=ROOT, timeout=300)
  assert proc.returncode == 2 and proc.stderr.startswith("error: ")
  assert proc.stderr.strip().count("\n") == 0 and not (tmp_path / "q.npz").exists()
