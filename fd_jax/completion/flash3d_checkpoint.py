"""Flash3D parameters: the official torch state dict <-> fd_jax's `.npz` (numpy only).

Official names (`GaussianPredictor.state_dict()` of github.com/eldar/flash3d, P =
"models.unidepth_extended."):
  P + "encoder.encoder.<torchvision resnet50 name>"          e.g. layer2.0.downsample.1.weight
  P + "models.gauss_decoder_<l>.decoder.<i>.conv.conv.weight"  U-Net ConvBlocks, i = 0..9 in
                                                              the order (4,0), (4,1), ..., (0,1)
  P + "models.gauss_decoder_<l>.out.weight"                  the 1x1 output conv
  P + "models.depth.decoder.<i>.conv.conv.weight", i = 0..9;  P + "models.depth.decoder.10.conv.*"
                                                              the output conv of scale 0
Tensors are float32; convolution weights OIHW there, HWIO here. Known keys that are not
parameters of the forward pass are ignored (see `IGNORED`); anything else is "unknown".

The `.npz` holds one array per `fd_jax.completion.flash3d.param_shapes` key ("encoder/conv1/w", ...)
and `__manifest__`, a JSON string: {"format": FORMAT, "version": VERSION, "layers": L,
"shapes": {key: shape}, "source": {...}}. `load_params` checks it against the
architecture and raises `UserError` naming the first problem.
"""

from __future__ import annotations

import json
import os
import re

import numpy as np

from fd_jax.completion import flash3d
from fd_jax.data import writers
from fd_jax.errors import UserError

__all__ = [
    "FORMAT",
    "VERSION",
    "PREFIX",
    "IGNORED",
    "official_names",
    "checkpoint_layers",
    "convert_state_dict",
    "predictor_from_config",
    "save_params",
    "load_params",
]

FORMAT = "fd_jax.completion.flash3d"
VERSION = 1
PREFIX = "models.unidepth_extended."
MANIFEST_KEY = "__manifest__"
# (pattern, why it is not needed): keys of the official checkpoint the forward pass never reads.
IGNORED = (
    (re.escape(PREFIX) + r"encoder\.encoder\.fc\.", "the ResNet's ImageNet classifier (unused)"),
    (r".*\.num_batches_tracked$", "batch-norm step counters"),
    (r"backproject_depth\.", "unprojection buffers (recomputed from the intrinsics)"),
    (re.escape(PREFIX) + r"unidepth\.",
     "the UniDepth depth network (depth comes from fd_jax's depth backend)"),
)
_BN = {"scale": "weight", "bias": "bias", "mean": "running_mean", "var": "running_var"}


def _official_name(key: str) -> str:
  """fd_jax key ("encoder/layer1/0/conv1/w") -> official state-dict name."""
  *path, leaf = key.split("/")
  if path[0] == "encoder":
    parts = path[1:]
    if len(parts) > 1 and parts[-2] == "downsample":  # nn.Sequential(conv, bn)
      parts = parts[:-1] + ["0" if parts[-1] == "conv" else "1"]
    module = PREFIX + "encoder.encoder." + ".".join(parts)
  else:
    decoder = "models.depth" if path[0] == "depth" else (
        "models.gauss_decoder_" + path[0].split("_")[1])
    block = path[1]
    if block == "out":
      module = f"{PREFIX}{decoder}.out"
    elif block == "outconv_0":  # a bare Conv3x3: .conv is the nn.Conv2d
      module = f"{PREFIX}{decoder}.decoder.10.conv"
    else:
      _, s, j = block.split("_")
      module = f"{PREFIX}{decoder}.decoder.{2 * (4 - int(s)) + int(j)}.conv.conv"
  if leaf == "w":
    return module + ".weight"
  if leaf == "b":
    return module + ".bias"
  return module + "." + _BN[leaf]


def official_names(layers: int = 2) -> dict[str, str]:
  """{official name: fd_jax key} of every parameter of an L-layer model."""
  return {_official_name(k): k for k in flash3d.param_shapes(layers)}


def checkpoint_layers(state_dict) -> int:
  """Gaussians per pixel of an official state dict: its number of Gaussian decoders."""
  found = set()
  for name in state_dict:
    m = re.fullmatch(re.escape(PREFIX) + r"models\.gauss_decoder_(\d+)\.out\.weight", name)
    if m:
      found.add(int(m.group(1)))
  if not found:
    raise UserError(f"no Flash3D Gaussian decoder in the checkpoint (no key "
                    f"'{PREFIX}models.gauss_decoder_0.out.weight'); is it a Flash3D model?")
  if found != set(range(len(found))):
    raise UserError(f"Gaussian decoders {sorted(found)} are not numbered 0..{len(found) - 1}")
  return len(found)


def _torch_shape(shape):
  return (shape[3], shape[2], shape[0], shape[1]) if len(shape) == 4 else tuple(shape)


def convert_state_dict(state_dict, *, allow_unknown: bool = False):
  """Official {name: numpy array} -> (flat fd_jax params, report dict).

  Missing parameters, shape mismatches and (unless `allow_unknown`) unknown keys raise
  `UserError` naming the keys. The report lists converted, ignored (with the reason) and
  unknown keys.
  """
  layers = checkpoint_layers(state_dict)
  names = official_names(layers)
  shapes = flash3d.param_shapes(layers)
  missing = sorted(n for n in names if n not in state_dict)
  if missing:
    raise UserError(f"checkpoint lacks {len(missing)} Flash3D parameter(s): "
                    + ", ".join(missing[:8]) + (" ..." if len(missing) > 8 else ""))
  ignored, unknown = {}, []
  for name in state_dict:
    if name in names:
      continue
    why = next((w for pattern, w in IGNORED if re.match(pattern, name)), None)
    if why is None:
      unknown.append(name)
    else:
      ignored.setdefault(why, []).append(name)
  if unknown and not allow_unknown:
    raise UserError(f"checkpoint has {len(unknown)} unknown key(s): " + ", ".join(unknown[:8])
                    + (" ..." if len(unknown) > 8 else "")
                    + " (a different architecture? pass --allow_unknown to convert anyway)")
  flat = {}
  for name, key in names.items():
    value = np.asarray(state_dict[name], np.float32)
    want = _torch_shape(shapes[key])
    if value.shape != want:
      raise UserError(f"checkpoint key {name} has shape {tuple(value.shape)}, the Flash3D "
                      f"architecture needs {want}")
    flat[key] = np.ascontiguousarray(value.transpose(2, 3, 1, 0)) if value.ndim == 4 else value
  report = {"layers": layers, "converted": len(flat),
            "ignored": {why: len(keys) for why, keys in ignored.items()},
            "ignored_keys": sorted(k for keys in ignored.values() for k in keys),
            "unknown_keys": sorted(unknown)}
  return flat, report


def save_params(path: str, flat: dict, *, source: dict | None = None) -> None:
  """Writes flat params and their manifest atomically (temp file + rename)."""
  layers = flash3d.gaussians_per_pixel(flash3d.unflatten(flat))
  manifest = {"format": FORMAT, "version": VERSION, "layers": layers,
              "sh_degree": flash3d.SH_DEGREE, "weight_layout": "HWIO",
              "shapes": {k: list(np.shape(v)) for k, v in sorted(flat.items())},
              "source": source or {}}
  arrays = {k: np.asarray(v, np.float32) for k, v in flat.items()}
  arrays[MANIFEST_KEY] = np.array(writers.dumps_json(manifest))
  with writers.atomic_write(path) as f:
    np.savez(f, **arrays)


def load_params(path: str):
  """`.npz` -> (nested params of numpy arrays, manifest). Raises UserError on any mismatch."""
  fix = "convert the official checkpoint with experiments/convert_flash3d.py"
  if not os.path.isfile(path):
    raise UserError(f"Flash3D parameters {path} not found; {fix}")
  try:
    with np.load(path, allow_pickle=False) as data:
      arrays = {k: data[k] for k in data.files}
  except (OSError, ValueError) as e:
    raise UserError(f"{path} is not a readable .npz ({e}); {fix}") from e
  if MANIFEST_KEY not in arrays:
    raise UserError(f"{path} has no {MANIFEST_KEY}: not written by convert_flash3d.py; {fix}")
  try:
    manifest = json.loads(str(arrays.pop(MANIFEST_KEY)))
  except json.JSONDecodeError as e:
    raise UserError(f"{path}: unreadable manifest ({e}); {fix}") from e
  if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
    raise UserError(f"{path}: format {manifest.get('format')!r} version "
                    f"{manifest.get('version')!r}, expected {FORMAT!r} version {VERSION}; {fix}")
  layers = manifest.get("layers")
  if not isinstance(layers, int) or layers < 1:
    raise UserError(f"{path}: manifest layers {layers!r} is not a positive integer; {fix}")
  shapes = flash3d.param_shapes(layers)
  missing = sorted(set(shapes) - set(arrays))
  extra = sorted(set(arrays) - set(shapes))
  if missing or extra:
    raise UserError(f"{path}: " + (f"missing {', '.join(missing[:5])} " if missing else "")
                    + (f"unexpected {', '.join(extra[:5])} " if extra else "")
                    + f"for a {layers}-layer Flash3D; {fix}")
  for key, shape in shapes.items():
    if arrays[key].shape != shape:
      raise UserError(f"{path}: {key} has shape {arrays[key].shape}, expected {shape}; {fix}")
    if arrays[key].dtype != np.float32:
      raise UserError(f"{path}: {key} is {arrays[key].dtype}, expected float32; {fix}")
  return flash3d.unflatten(arrays), manifest


def predictor_from_config(config) -> flash3d.Flash3DPredictor:
  """The registry entry: `predictor.params` (.npz), `predictor.flash3d_layers`,
  `predictor.flash3d_keep_border` (the `input.pad` band's Gaussians, as official Flash3D),
  `input.pad`."""
  path = config.predictor.params
  if not path:
    raise UserError("predictor.backend=flash3d needs --config.predictor.params=FILE.npz "
                    "(convert the official checkpoint with experiments/convert_flash3d.py)")
  params, _ = load_params(path)
  keep_border = bool(config.predictor.flash3d_keep_border)
  return flash3d.Flash3DPredictor(params, pad=int(config.input.pad),
                                  layers=int(config.predictor.flash3d_layers),
                                  keep_border=keep_border)
