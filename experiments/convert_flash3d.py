r"""Converts the official Flash3D checkpoint (torch) into fd_jax's `.npz` parameters.

  pip install -e '.[convert]'   # torch (CPU) is only needed here
  huggingface-cli download einsafutdinov/flash3d model_re10k_v2.pth --local-dir ckpt
  python experiments/convert_flash3d.py --checkpoint ckpt/model_re10k_v2.pth \
      --output flash3d_re10k_v2.npz
  python experiments/complete_scene.py --workdir runs/flash3d \
      --config configs/default.py:paper --config.predictor.backend=flash3d \
      --config.predictor.params=flash3d_re10k_v2.npz

The checkpoint is `{"model": state_dict, "optimiser": ..., "step": ...}`. Known keys the
forward pass does not use (the ResNet's classifier, batch-norm counters, unprojection
buffers, UniDepth if present) are listed and skipped; unknown or missing keys and shape
mismatches are errors that name the key. The output is written atomically.
"""

import hashlib
import os

from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

# pylint: disable=g-import-not-at-top,wrong-import-position
from fd_jax.completion import flash3d, flash3d_checkpoint
from fd_jax.errors import UserError
# pylint: enable=g-import-not-at-top,wrong-import-position

_CHECKPOINT = flags.DEFINE_string("checkpoint", None, "Official Flash3D .pth file.",
                                  required=True)
_OUTPUT = flags.DEFINE_string("output", None, "Output .npz.", required=True)
_ALLOW_UNKNOWN = flags.DEFINE_bool("allow_unknown", False,
                                   "Convert even if the checkpoint has unknown keys.")


def _sha256(path: str) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for chunk in iter(lambda: f.read(1 << 24), b""):
      h.update(chunk)
  return h.hexdigest()


def load_state_dict(path: str) -> dict:
  """torch checkpoint -> {name: float32 numpy array} of its "model" entry."""
  if not os.path.isfile(path):
    raise UserError(f"checkpoint {path} not found (download model_re10k_v2.pth from "
                    "huggingface.co/einsafutdinov/flash3d)")
  try:
    import torch  # pylint: disable=import-outside-toplevel
  except ImportError as e:
    raise UserError("the converter needs torch: pip install -e '.[convert]'") from e
  try:
    # weights_only: a checkpoint is data; it holds tensors, dicts and numbers only.
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
  except Exception as e:  # pylint: disable=broad-except
    raise UserError(f"cannot read {path} as a torch checkpoint: {str(e).splitlines()[0]}") from e
  if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("model"), dict):
    raise UserError(f"{path} has no 'model' state dict; is it a Flash3D training checkpoint?")
  return {k: v.detach().float().numpy() if torch.is_tensor(v) else v
          for k, v in checkpoint["model"].items()}


def convert(checkpoint: str, output: str, *, allow_unknown: bool = False) -> dict:
  """Converts and writes `output`; returns the conversion report."""
  if not output.endswith(".npz"):
    raise UserError(f"--output {output} must end in .npz")
  state_dict = load_state_dict(checkpoint)
  flat, report = flash3d_checkpoint.convert_state_dict(state_dict, allow_unknown=allow_unknown)
  source = {"checkpoint": os.path.basename(checkpoint), "sha256": _sha256(checkpoint),
            "ignored": report["ignored"], "unknown_keys": report["unknown_keys"]}
  flash3d_checkpoint.save_params(output, flat, source=source)
  report["num_params"] = flash3d.num_params(flash3d.unflatten(flat))
  return report


def main(argv):
  cli.no_extra_args(argv)
  if not _OUTPUT.value.endswith(".npz"):
    raise UserError(f"--output {_OUTPUT.value} must end in .npz")
  cli.check_output_file(_OUTPUT.value, "--output")
  report = convert(_CHECKPOINT.value, _OUTPUT.value, allow_unknown=_ALLOW_UNKNOWN.value)
  print(f"converted {report['converted']} tensors ({report['num_params']:,} parameters, "
        f"{report['layers']} Gaussians per pixel) -> {_OUTPUT.value}")
  for why, n in report["ignored"].items():
    print(f"  ignored {n} key(s): {why}")
  for name in report["unknown_keys"]:
    print(f"  UNKNOWN key (not converted): {name}")


if __name__ == "__main__":
  cli.run(main)
