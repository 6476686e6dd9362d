"""Flash3D: the learned per-pixel Gaussian predictor (Szymanowicz et al. 2024), in JAX.

Network (the published RealEstate10k model, `model_re10k_v2.pth`):
  input   image [B, H, W, 3] in [0, 1] and depth [B, H, W] metres, H and W multiples of
          32; x = (concat(image, depth / 20) - 0.45) / 0.225, NHWC float32.
  encoder ResNet-50 (torchvision layout, 4-channel 7x7 stride-2 first conv WITH bias, batch
          norm in inference mode). Features: f0 = conv1(x) BEFORE bn1 ("pre_bn": it keeps the
          absolute colour), f1 = layer1(maxpool(relu(bn1(f0)))), f2..f4 = layer2..4; strides
          2, 4, 8, 16, 32 and channels 64, 256, 512, 1024, 2048.
  decoder monodepth2 U-Net, for level s = 4..0: x = ConvBlock(x); x = nearest x2 upsample;
          concat f_{s-1} (s > 0); x = ConvBlock(x). ConvBlock = reflection pad 1, 3x3 conv,
          ELU. Gaussian decoders (one per layer) use widths 32, 32, 64, 128, 256 for s = 0..4
          and end in a 1x1 conv to 23 channels split as offset 3, opacity 1, scale 3,
          rotation 4, colour DC 3, SH rest 9 (3 coefficients x RGB, coefficient-major).
          The depth decoder uses widths 16, 32, 64, 128, 256 and ends in a reflection-padded
          3x3 conv to L - 1 channels at full resolution (scale 0 only).
  layers  L Gaussians per pixel (2 in the published model). depth_0 = the input depth;
          depth_l = depth_{l-1} + exp(clip(d_l, -10, 6)) (cumulative increments behind it).
  params  opacity = sigmoid(o); scale = 0.01 exp(s) (metres); rotation = s / |s| (w, x, y, z);
          SH degree 1 in the 3DGS convention (colour = max(SH(dir) + 0.5, 0)); the offset is
          added in metres, NOT scaled by depth:
            mean = depth_l * K^-1 [u + 0.5, v + 0.5, 1] + offset   (camera coordinates).

`Flash3DPredictor` implements `fd_jax.completion.predictor.GaussianPredictor`: it zero-pads the image
(the depth replicates its border, as Flash3D's data loader does) by `pad` pixels per side
plus what makes the size a multiple of 32, shifts the intrinsics to match (cx + left, the
exact shift) and runs the network. Its output layout, layer-major and row-major per layer:
  keep_border=False  N = L * H * W: the UNPADDED pixels only (the band is cropped);
  keep_border=True   N = L * (H + 2 pad) * (W + 2 pad): the pixels of the `pad`-px band as
                     well, as official Flash3D renders them (it unprojects and renders all
                     L x (H + 64) x (W + 64) Gaussians). Band pixel (u, v), u in [-pad, W + pad),
                     sits on the ray K^-1 [u + 0.5, v + 0.5, 1] of the unpadded camera, i.e.
                     the padded camera's ray (cx + pad) at u + pad. Only the rows/columns added
                     to reach a multiple of 32 are cropped (none at official sizes).
`border` (px per side: `pad` or 0) tells `fd_jax.completion.merge.keep_pixels` the layout.

Parameters are a nested dict of arrays (see `param_shapes` for every leaf); convolution
weights are HWIO, batch norm has `scale`, `bias`, `mean`, `var` (eps 1e-5). Checkpoint
conversion and the `.npz` format live in `fd_jax.completion.flash3d_checkpoint`. Library functions
are undecorated; `Flash3DPredictor` jits its forward once per image size.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from fd_jax.completion import predictor as predictor_lib
from fd_jax.errors import UserError
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs

__all__ = [
    "RESNET50_BLOCKS",
    "ENCODER_CHANNELS",
    "GAUSS_DECODER_CHANNELS",
    "DEPTH_DECODER_CHANNELS",
    "GAUSS_SPLITS",
    "param_shapes",
    "num_params",
    "gaussians_per_pixel",
    "unflatten",
    "flatten",
    "init_params",
    "encoder",
    "encoder_stage",
    "decoder_level",
    "decoder_trunk",
    "gaussian_decoder",
    "depth_decoder",
    "forward",
    "network_padding",
    "predict_gaussians",
    "Flash3DPredictor",
]

RESNET50_BLOCKS = (3, 4, 6, 3)
ENCODER_CHANNELS = (64, 256, 512, 1024, 2048)
GAUSS_DECODER_CHANNELS = (32, 32, 64, 128, 256)
DEPTH_DECODER_CHANNELS = (16, 32, 64, 128, 256)
GAUSS_SPLITS = (("offset", 3), ("opacity", 1), ("scale", 3), ("rotation", 4),
                ("features_dc", 3), ("features_rest", 9))
SH_DEGREE = 1
INPUT_MEAN = 0.45
INPUT_STD = 0.225
DEPTH_INPUT_DIVISOR = 20.0  # Flash3D: "put depth in a similar range to RGB".
DEPTH_INCREMENT_CLIP = (-10.0, 6.0)
SCALE_LAMBDA = 0.01
BN_EPS = 1e-5
SIZE_MULTIPLE = 32  # Five stride-2 stages: skips only line up at multiples of 32.


# --- structure -------------------------------------------------------------------------


def _conv(shapes, name, k, cin, cout, bias):
  shapes[f"{name}/w"] = (k, k, cin, cout)
  if bias:
    shapes[f"{name}/b"] = (cout,)


def _bn(shapes, name, c):
  for leaf in ("scale", "bias", "mean", "var"):
    shapes[f"{name}/{leaf}"] = (c,)


def _decoder_shapes(shapes, prefix, widths):
  for s in range(4, -1, -1):
    cin = ENCODER_CHANNELS[-1] if s == 4 else widths[s + 1]
    _conv(shapes, f"{prefix}/upconv_{s}_0", 3, cin, widths[s], True)
    cin = widths[s] + (ENCODER_CHANNELS[s - 1] if s > 0 else 0)
    _conv(shapes, f"{prefix}/upconv_{s}_1", 3, cin, widths[s], True)


def param_shapes(layers: int = 2) -> dict[str, tuple[int, ...]]:
  """Flat {"a/b/c": shape} of every parameter of a Flash3D model with `layers` layers."""
  if layers < 1:
    raise ValueError(f"Flash3D needs at least one Gaussian per pixel, got {layers}")
  shapes: dict[str, tuple[int, ...]] = {}
  _conv(shapes, "encoder/conv1", 7, 4, 64, True)
  _bn(shapes, "encoder/bn1", 64)
  cin = 64
  for stage, blocks in enumerate(RESNET50_BLOCKS, start=1):
    width = 64 * 2 ** (stage - 1)
    for b in range(blocks):
      name = f"encoder/layer{stage}/{b}"
      _conv(shapes, f"{name}/conv1", 1, cin, width, False)
      _bn(shapes, f"{name}/bn1", width)
      _conv(shapes, f"{name}/conv2", 3, width, width, False)
      _bn(shapes, f"{name}/bn2", width)
      _conv(shapes, f"{name}/conv3", 1, width, 4 * width, False)
      _bn(shapes, f"{name}/bn3", 4 * width)
      if b == 0:
        _conv(shapes, f"{name}/downsample/conv", 1, cin, 4 * width, False)
        _bn(shapes, f"{name}/downsample/bn", 4 * width)
      cin = 4 * width
  if layers > 1:
    _decoder_shapes(shapes, "depth", DEPTH_DECODER_CHANNELS)
    _conv(shapes, "depth/outconv_0", 3, DEPTH_DECODER_CHANNELS[0], layers - 1, True)
  n_out = sum(n for _, n in GAUSS_SPLITS)
  for layer in range(layers):
    _decoder_shapes(shapes, f"gauss_{layer}", GAUSS_DECODER_CHANNELS)
    _conv(shapes, f"gauss_{layer}/out", 1, GAUSS_DECODER_CHANNELS[0], n_out, True)
  return shapes


def _is_buffer(key: str) -> bool:
  return key.endswith("/mean") or key.endswith("/var")


def num_params(params) -> int:
  """Trainable parameters (batch-norm running statistics excluded, as torch counts)."""
  return sum(int(np.prod(np.shape(v))) for k, v in flatten(params).items()
             if not _is_buffer(k))


def gaussians_per_pixel(params) -> int:
  """Number of Gaussian decoders (layers) in a parameter pytree."""
  n = sum(1 for k in params if k.startswith("gauss_"))
  if n == 0:
    raise ValueError("parameters hold no Gaussian decoder (gauss_0, ...)")
  return n


def flatten(tree, prefix: str = "") -> dict:
  """Nested dicts -> {"a/b/c": leaf}."""
  out = {}
  for k, v in tree.items():
    key = f"{prefix}{k}"
    if isinstance(v, dict):
      out.update(flatten(v, key + "/"))
    else:
      out[key] = v
  return out


def unflatten(flat: dict) -> dict:
  """{"a/b/c": leaf} -> nested dicts."""
  tree: dict = {}
  for key, v in flat.items():
    node = tree
    *path, leaf = key.split("/")
    for p in path:
      node = node.setdefault(p, {})
    node[leaf] = v
  return tree


def init_params(key: jax.Array, layers: int = 2) -> dict:
  """Random parameters (numpy float32) for tests and benchmarks, NOT a trained model.

  Drawn on the host from a seed derived from `key` (fast and reproducible).
  Convolutions: He-normal (fan-out, torchvision's ResNet init), biases 0; batch norm is
  the identity (mean 0, var 1, scale 1) except each block's last one (scale 0.2), so the
  untrained residual stack keeps unit-order activations. The output convs follow Flash3D's
  init (Xavier-uniform with per-split gains, scale bias log 0.02, depth bias -0.1), so the
  raw outputs are in a sane range: opacities near 0.5, scales near 2e-4 m.
  """
  rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())
  flat = {}
  for name, shape in param_shapes(layers).items():
    leaf = name.rsplit("/", 1)[1]
    if leaf == "w":
      fan_out = shape[0] * shape[1] * shape[3]
      flat[name] = rng.normal(0.0, math.sqrt(2.0 / fan_out), shape)
    elif leaf in ("b", "bias", "mean"):
      flat[name] = np.zeros(shape)
    else:  # scale, var
      flat[name] = np.full(shape, 0.2 if name.endswith("bn3/scale") else 1.0)
  for layer in range(layers):
    flat[f"gauss_{layer}/out/w"], flat[f"gauss_{layer}/out/b"] = _init_gauss_out(rng)
  if layers > 1:
    flat["depth/outconv_0/w"] = _xavier(rng, (3, 3, DEPTH_DECODER_CHANNELS[0], layers - 1), 0.1)
    flat["depth/outconv_0/b"] = np.full((layers - 1,), -0.1)
  return unflatten({k: np.asarray(v, np.float32) for k, v in flat.items()})


def _xavier(rng, shape, gain):
  fan_in = shape[0] * shape[1] * shape[2]
  fan_out = shape[0] * shape[1] * shape[3]
  bound = gain * math.sqrt(6.0 / (fan_in + fan_out))
  return rng.uniform(-bound, bound, shape)


def _init_gauss_out(rng):
  """Flash3D's output init (layered_re10k gains: offset 0.2, opacity 1, scale 0.1, ...)."""
  gains = {"offset": 0.2, "opacity": 1.0, "scale": 0.1, "rotation": 1.0, "features_dc": 5.0,
           "features_rest": 1.0}
  biases = {"scale": math.log(0.02)}
  cin = GAUSS_DECODER_CHANNELS[0]
  # Xavier over each split's own fan-out, as torch's init of the weight slice does.
  ws = [_xavier(rng, (1, 1, cin, n), gains[name]) for name, n in GAUSS_SPLITS]
  bs = [np.full((n,), biases.get(name, 0.0)) for name, n in GAUSS_SPLITS]
  return np.concatenate(ws, -1), np.concatenate(bs)


# --- layers ----------------------------------------------------------------------------


def _conv2d(x, p, *, stride=1, padding=0):
  """NHWC x HWIO convolution with zero padding, plus the optional bias."""
  y = jax.lax.conv_general_dilated(
      x, p["w"], window_strides=(stride, stride), padding=[(padding, padding)] * 2,
      dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=jax.lax.Precision.HIGHEST)
  return y + p["b"] if "b" in p else y


def _batch_norm(x, p):
  inv = p["scale"] * jax.lax.rsqrt(p["var"] + BN_EPS)
  return (x - p["mean"]) * inv + p["bias"]


def _conv_block(x, p, *, elu=True):
  """monodepth2 ConvBlock: reflection pad 1, 3x3 conv, ELU."""
  x = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
  x = _conv2d(x, p)
  return jax.nn.elu(x) if elu else x


def _upsample2(x):
  return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


def _max_pool(x):
  return jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, 3, 3, 1), (1, 2, 2, 1),
                               ((0, 0), (1, 1), (1, 1), (0, 0)))


def _bottleneck(x, p, stride):
  """torchvision ResNet v1.5 bottleneck (stride on the 3x3 conv)."""
  y = jax.nn.relu(_batch_norm(_conv2d(x, p["conv1"]), p["bn1"]))
  y = jax.nn.relu(_batch_norm(_conv2d(y, p["conv2"], stride=stride, padding=1), p["bn2"]))
  y = _batch_norm(_conv2d(y, p["conv3"]), p["bn3"])
  if "downsample" in p:
    x = _batch_norm(_conv2d(x, p["downsample"]["conv"], stride=stride), p["downsample"]["bn"])
  return jax.nn.relu(y + x)


def encoder_stage(p, x, stage: int):
  """ResNet layer `stage` (1..4): its bottleneck blocks, the first one strided (not 1)."""
  for b in range(RESNET50_BLOCKS[stage - 1]):
    x = _bottleneck(x, p[str(b)], 2 if (b == 0 and stage > 1) else 1)
  return x


def encoder(p, image, depth):
  """image [B,H,W,3], depth [B,H,W] -> the five skip features (see module docstring)."""
  x = jnp.concatenate([image, depth[..., None] / DEPTH_INPUT_DIVISOR], -1)
  x = (x - INPUT_MEAN) / INPUT_STD
  f0 = _conv2d(x, p["conv1"], stride=2, padding=3)
  x = jax.nn.relu(_batch_norm(f0, p["bn1"]))
  features = [f0, encoder_stage(p["layer1"], _max_pool(x), 1)]
  for stage in (2, 3, 4):
    features.append(encoder_stage(p[f"layer{stage}"], features[-1], stage))
  return features


def decoder_level(p, x, skip, s: int):
  """One U-Net level s: ConvBlock, nearest x2, concat the skip (None at s = 0), ConvBlock."""
  x = _upsample2(_conv_block(x, p[f"upconv_{s}_0"]))
  if skip is not None:
    x = jnp.concatenate([x, skip], -1)
  return _conv_block(x, p[f"upconv_{s}_1"])


def decoder_trunk(p, features):
  """The five U-Net levels from f4 to full resolution -> [B, H, W, width_0]."""
  x = features[-1]
  for s in range(4, -1, -1):
    x = decoder_level(p, x, features[s - 1] if s > 0 else None, s)
  return x


def gaussian_decoder(p, features) -> dict:
  """One Gaussian layer's raw and activated parameters at full resolution.

  Returns offset [B,H,W,3] (m), opacity_logit [B,H,W], log_scale [B,H,W,3] (log metres),
  rotation [B,H,W,4] unit (w, x, y, z), features_dc [B,H,W,3], features_rest [B,H,W,3,3]
  (SH coefficient 1..3, RGB).
  """
  x = _conv2d(decoder_trunk(p, features), p["out"])
  parts = dict(zip([n for n, _ in GAUSS_SPLITS],
                   jnp.split(x, np.cumsum([n for _, n in GAUSS_SPLITS])[:-1], axis=-1)))
  rot = parts["rotation"]
  # torch.nn.functional.normalize: x / max(|x|, 1e-12).
  rot = rot / jnp.maximum(jnp.linalg.norm(rot, axis=-1, keepdims=True), 1e-12)
  return {
      "offset": parts["offset"],
      "opacity_logit": parts["opacity"][..., 0],
      # log(0.01 exp(s)) without rounding exp; exp(log_scale) is Flash3D's scale.
      "log_scale": parts["scale"] + math.log(SCALE_LAMBDA),
      "rotation": rot,
      "features_dc": parts["features_dc"],
      "features_rest": parts["features_rest"].reshape(*x.shape[:3], 3, 3),
  }


def depth_decoder(p, features, depth):
  """Layer depths [B, H, W, L]: the input depth, then cumulative exp(clip(d)) increments."""
  x = _conv_block(decoder_trunk(p, features), p["outconv_0"], elu=False)
  increments = jnp.exp(jnp.clip(x, *DEPTH_INCREMENT_CLIP))
  return jnp.cumsum(jnp.concatenate([depth[..., None], increments], -1), axis=-1)


def forward(params, image, depth) -> dict:
  """The network on an already padded batch: image [B,H,W,3], depth [B,H,W] (H, W % 32 == 0).

  Returns the `gaussian_decoder` fields stacked per layer on axis 1 ([B, L, H, W, ...])
  plus "depth" [B, L, H, W] (metres, layer 0 = the input depth).
  """
  h, w = image.shape[1:3]
  if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
    raise ValueError(f"Flash3D input {w}x{h} must be a multiple of {SIZE_MULTIPLE}; "
                     "pad it (see network_padding)")
  layers = gaussians_per_pixel(params)
  features = encoder(params["encoder"], image, depth)
  outs = [gaussian_decoder(params[f"gauss_{l}"], features) for l in range(layers)]
  result = {k: jnp.stack([o[k] for o in outs], 1) for k in outs[0]}
  if layers > 1:
    result["depth"] = jnp.moveaxis(depth_decoder(params["depth"], features, depth), -1, 1)
  else:
    result["depth"] = depth[:, None]
  return result


# --- the predictor ---------------------------------------------------------------------


def network_padding(width: int, height: int, pad: int) -> tuple[int, int, int, int]:
  """(left, top, right, bottom): `pad` per side, plus up to the next multiple of 32.

  The extra rows/columns are split evenly, the odd one going right/bottom.
  """
  if pad < 0:
    raise ValueError(f"padding must be >= 0, got {pad}")
  def split(n):
    total = -(n + 2 * pad) % SIZE_MULTIPLE
    return pad + total // 2, pad + total - total // 2
  left, right = split(width)
  top, bottom = split(height)
  return left, top, right, bottom


def predict_gaussians(params, image, depth, camera: camera_lib.Camera, *, pad: int = 0,
                      layers: int | None = None, keep_border: bool = False) -> gs.GaussianScene:
  """The `GaussianPredictor` computation (see module docstring); jit it with the options.

  Pixels whose depth is not finite and positive enter the network as depth 0 and give
  invalid Gaussians (in the band: those next to such edge pixels, as the depth is
  replicated). `layers` keeps the first layers only (None: all of the model's);
  `keep_border` keeps the `pad`-px band around the image.
  """
  height, width = camera.height, camera.width
  n_layers = gaussians_per_pixel(params) if layers is None else layers
  left, top, right, bottom = network_padding(width, height, pad)
  valid = jnp.isfinite(depth) & (depth > 0)
  depth_in = jnp.where(valid, depth, 0.0)
  # Flash3D's loader: T.Pad (zeros) for the image, replicate for a given depth map.
  image_p = jnp.pad(image, ((top, bottom), (left, right), (0, 0)))
  depth_p = jnp.pad(depth_in, ((top, bottom), (left, right)), mode="edge")
  valid_p = jnp.pad(valid, ((top, bottom), (left, right)), mode="edge")
  out = forward(params, image_p[None], depth_p[None])
  border = pad if keep_border else 0
  # The kept grid: the image plus `border` px per side, at (top - border, left - border).
  y0, x0 = top - border, left - border
  kept_h, kept_w = height + 2 * border, width + 2 * border
  out = {k: v[0, :n_layers, y0:y0 + kept_h, x0:x0 + kept_w] for k, v in out.items()}
  valid_k = valid_p[y0:y0 + kept_h, x0:x0 + kept_w]
  # Rays of the kept grid = rays of the unpadded camera extended by `border` px per side.
  rays = predictor_lib.pixel_rays(camera_lib.pad(camera, border, border, border, border))
  means = out["depth"][..., None] * rays + out["offset"]
  n = n_layers * kept_h * kept_w
  sh = jnp.concatenate([out["features_dc"][..., None, :], out["features_rest"]], -2)
  return gs.make_scene(
      means=means.reshape(n, 3), quats=out["rotation"].reshape(n, 4),
      log_scales=out["log_scale"].reshape(n, 3),
      opacity_logits=out["opacity_logit"].reshape(n), sh=sh.reshape(n, 4, 3),
      valid=jnp.tile(valid_k.reshape(-1), n_layers), sh_degree=SH_DEGREE)


@functools.lru_cache(maxsize=None)
def _jitted_predict(pad: int, layers: int, keep_border: bool):
  """One jitted `predict_gaussians` per option set, shared by every predictor instance
  (parameters are arguments, so new weights reuse the compiled code)."""
  return jax.jit(functools.partial(predict_gaussians, pad=pad, layers=layers,
                                   keep_border=keep_border))


class Flash3DPredictor:
  """`GaussianPredictor` running Flash3D; compiles once per image size.

  `keep_border=True` returns the Gaussians of the `pad`-px band too (official Flash3D;
  the config default, `predictor.flash3d_keep_border`); `border` is then `pad`, else 0.
  The library default (False) returns the H x W pixels only.
  """

  def __init__(self, params, *, pad: int = 0, layers: int = 0, keep_border: bool = False):
    self.params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
    available = gaussians_per_pixel(self.params)
    if not 0 <= layers <= available:
      raise UserError(f"predictor.flash3d_layers={layers} but the model has {available} "
                      f"layers; use 0 (all) to {available}")
    if pad < 0:
      raise UserError(f"input.pad must be >= 0, got {pad}")
    self.pad = int(pad)
    self.layers = int(layers) or available
    self.keep_border = bool(keep_border)
    self._predict = _jitted_predict(self.pad, self.layers, self.keep_border)

  @property
  def border(self) -> int:
    """Pixels per side of Gaussians around the image: the layout is L x (H+2b) x (W+2b)."""
    return self.pad if self.keep_border else 0

  def __call__(self, image, depth, camera) -> gs.GaussianScene:
    image = jnp.asarray(image, jnp.float32)
    depth = jnp.asarray(depth, jnp.float32)
    if image.shape != (camera.height, camera.width, 3) or depth.shape != image.shape[:2]:
      raise ValueError(f"image {image.shape} / depth {depth.shape} do not match the "
                       f"{camera.width}x{camera.height} camera")
    return self._predict(self.params, image, depth, camera)
