"""Shared plumbing of the torch-based host backends: extras, devices, dtypes, model folders.

Every real-model backend (fd_jax.backends.diffusion_inpaint, fd_jax.backends.vlm_caption,
fd_jax.backends.learned_depth) loads weights from a local folder only: `local_files_only=True`
on every `from_pretrained` and the Hugging Face hub switched offline for the call
(`offline_hub`), so a missing file is a `UserError` naming the folder, never a
download. Devices are 'cpu', 'cuda', 'cuda:N' or 'auto' (cuda when available);
dtypes 'float32', 'float16', 'bfloat16' or 'auto' (float16 on cuda, float32 on cpu).

torch is imported inside the functions, so this module imports without the extras.
"""

from __future__ import annotations

import contextlib
import glob
import importlib
import logging
import os

from fd_jax.errors import UserError

__all__ = [
    "require_extra",
    "resolve_device",
    "resolve_dtype",
    "check_model_dir",
    "find_weights",
    "offline_hub",
    "torch_generator",
]

_WEIGHT_PATTERNS = ("*.safetensors", "*.bin", "*.safetensors.index.json", "*.bin.index.json")
_DTYPES = ("float32", "float16", "bfloat16")


def require_extra(modules, *, extra: str, what: str) -> None:
  """Imports `modules` or raises a UserError naming the pip extra that provides them."""
  for name in modules:
    try:
      importlib.import_module(name)
    except ImportError as e:
      raise UserError(f"{what} needs the [{extra}] extra ({name} is missing: {e}): "
                      f"pip install -e '.[{extra}]'") from None


def resolve_device(name: str, *, what: str) -> str:
  """'auto' -> 'cuda' when torch sees a GPU, else 'cpu'; a cuda request needs a GPU."""
  import torch  # pylint: disable=g-import-not-at-top
  name = str(name).strip().lower()
  if name == "auto":
    return "cuda" if torch.cuda.is_available() else "cpu"
  if name == "cpu":
    return "cpu"
  if name == "cuda" or name.startswith("cuda:"):
    if not torch.cuda.is_available():
      raise UserError(f"{what}.device={name} but torch sees no CUDA GPU (torch "
                      f"{torch.__version__}); use --config.{what}.device=cpu or auto")
    if ":" in name:
      index = name.split(":", 1)[1]
      if not index.isdigit() or int(index) >= torch.cuda.device_count():
        raise UserError(f"{what}.device={name}: there are {torch.cuda.device_count()} CUDA "
                        "devices")
    return name
  raise UserError(f"unknown {what}.device {name!r}; use cpu, cuda, cuda:N or auto")


def resolve_dtype(name: str, device: str, *, what: str):
  """The torch dtype for `name` on `device` ('auto': float16 on cuda, float32 on cpu)."""
  import torch  # pylint: disable=g-import-not-at-top
  name = str(name).strip().lower()
  if name == "auto":
    name = "float16" if device.startswith("cuda") else "float32"
  if name not in _DTYPES:
    raise UserError(f"unknown {what}.dtype {name!r}; use auto, {', '.join(_DTYPES)}")
  if name == "float16" and device == "cpu":
    logging.warning("%s.dtype=float16 on cpu: many CPU kernels are slow or missing in half "
                    "precision; float32 or bfloat16 is the usual choice there", what)
  return getattr(torch, name)


def find_weights(folder: str) -> list[str]:
  """Weight files (safetensors, bin, or a sharded index) directly inside `folder`."""
  found = []
  for pattern in _WEIGHT_PATTERNS:
    found.extend(glob.glob(os.path.join(folder, pattern)))
  return sorted(found)


def check_model_dir(path: str, *, what: str, needs_weights: bool = True,
                    required=("config.json",), example: str = "") -> str:
  """Validates a local model folder; returns its absolute path.

  Args:
    path: the configured folder.
    what: the config key, e.g. 'depth.model_path', for the messages.
    needs_weights: whether weight files must sit directly in the folder.
    required: file names that must exist in the folder.
    example: a model id shown in the message for an empty path.
  """
  hint = f" (e.g. a local copy of {example})" if example else ""
  if not path:
    raise UserError(f"--config.{what}=DIR is required: a local model folder{hint}; "
                    "models are never downloaded")
  path = os.path.abspath(os.path.expanduser(str(path)))
  if not os.path.isdir(path):
    raise UserError(f"{what} {path} is not a folder; give a local model folder{hint}")
  for name in required:
    if not os.path.isfile(os.path.join(path, name)):
      raise UserError(f"{what} {path} has no {name}: it is not a complete model folder "
                      "(copy the whole model, e.g. with `huggingface-cli download "
                      "--local-dir`)")
  if needs_weights and not find_weights(path):
    raise UserError(f"{what} {path} has no weights (*.safetensors or *.bin); the download "
                    "is incomplete")
  return path


@contextlib.contextmanager
def offline_hub():
  """Sets HF_HUB_OFFLINE / TRANSFORMERS_OFFLINE for the block, restoring them afterwards.

  With local folders and `local_files_only=True` nothing is fetched anyway; this also
  stops libraries that look up optional files (e.g. a custom pipeline) from trying.
  """
  keys = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE")
  saved = {k: os.environ.get(k) for k in keys}
  os.environ.update({k: "1" for k in keys})
  hub_constants = None
  try:
    from huggingface_hub import constants as hub_constants  # pylint: disable=g-import-not-at-top
  except ImportError:
    pass
  saved_const = getattr(hub_constants, "HF_HUB_OFFLINE", None)
  if hub_constants is not None:  # read once at import; the env var alone is too late
    hub_constants.HF_HUB_OFFLINE = True
  try:
    yield
  finally:
    for k, v in saved.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v
    if hub_constants is not None:
      hub_constants.HF_HUB_OFFLINE = saved_const


def load_pretrained(path: str, *, what: str, processor_cls, model_cls, **model_kwargs):
  """(processor, model) from a local folder, offline; a load failure is a UserError
  that names `what` and the folder, with the library's first line of explanation."""
  try:
    with offline_hub():
      processor = processor_cls.from_pretrained(path, local_files_only=True)
      model = model_cls.from_pretrained(path, local_files_only=True, **model_kwargs)
  except (OSError, ValueError, KeyError) as e:
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    raise UserError(f"cannot load {what} from {path}: {first}") from None
  return processor, model


def torch_generator(seed: int, device: str):
  """A torch.Generator on `device` seeded with `seed` (taken modulo 2**63)."""
  import torch  # pylint: disable=g-import-not-at-top
  return torch.Generator(device).manual_seed(int(seed) % (2**63))
