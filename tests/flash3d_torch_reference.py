"""An independent torch rendering of the published Flash3D network, for tests only.

Written from the architecture of github.com/eldar/flash3d (torchvision ResNet-50 with a
4-channel first conv, monodepth2 decoders, `UniDepthExtended.forward`, `BackprojectDepth`
with the "forward" half-pixel shift), with the SAME module names, so `state_dict()` has
the official checkpoint's keys and shapes (the depth network is left out, as in the
published checkpoint). `official_gaussians` adds what surrounds the network in the
official code (the re10k loader's padding and intrinsics, `compute_gauss_means`, the
rearrangement `render_images` hands the rasterizer). Needs torch; import it after
`pytest.importorskip("torch")`.
"""

from collections import OrderedDict

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

# Training size of the published model (256x384 padded by 32) and its batch of 1 x 2 layers;
# only the shapes of the unprojection buffers depend on these.
TRAIN_HEIGHT, TRAIN_WIDTH, TRAIN_BATCH = 320, 448, 2


class Bottleneck(nn.Module):

  def __init__(self, inplanes, planes, stride=1, downsample=None):
    super().__init__()
    self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(planes)
    self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
    self.bn2 = nn.BatchNorm2d(planes)
    self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
    self.bn3 = nn.BatchNorm2d(planes * 4)
    self.relu = nn.ReLU()
    self.downsample = downsample

  def forward(self, x):
    out = self.relu(self.bn1(self.conv1(x)))
    out = self.relu(self.bn2(self.conv2(out)))
    out = self.bn3(self.conv3(out))
    identity = x if self.downsample is None else self.downsample(x)
    return self.relu(out + identity)


class ResNet50(nn.Module):
  """torchvision's resnet50 module tree, conv1 replaced as Flash3D does (4 in, with bias)."""

  def __init__(self):
    super().__init__()
    self.conv1 = nn.Conv2d(4, 64, kernel_size=7, stride=2, padding=3)  # bias=True
    self.bn1 = nn.BatchNorm2d(64)
    self.relu = nn.ReLU()
    self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
    self.inplanes = 64
    self.layer1 = self._make_layer(64, 3)
    self.layer2 = self._make_layer(128, 4, stride=2)
    self.layer3 = self._make_layer(256, 6, stride=2)
    self.layer4 = self._make_layer(512, 3, stride=2)
    self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
    self.fc = nn.Linear(2048, 1000)

  def _make_layer(self, planes, blocks, stride=1):
    downsample = nn.Sequential(
        nn.Conv2d(self.inplanes, planes * 4, 1, stride=stride, bias=False),
        nn.BatchNorm2d(planes * 4))
    layers = [Bottleneck(self.inplanes, planes, stride, downsample)]
    self.inplanes = planes * 4
    layers += [Bottleneck(self.inplanes, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


class ResnetEncoder(nn.Module):

  def __init__(self):
    super().__init__()
    self.encoder = ResNet50()

  def forward(self, x):
    e = self.encoder
    x = (x - 0.45) / 0.225
    x = e.conv1(x)
    features = [x]  # bn_order "pre_bn"
    x = e.relu(e.bn1(x))
    features.append(e.layer1(e.maxpool(x)))
    features.append(e.layer2(features[-1]))
    features.append(e.layer3(features[-1]))
    features.append(e.layer4(features[-1]))
    return features


class Conv3x3(nn.Module):

  def __init__(self, cin, cout):
    super().__init__()
    self.pad = nn.ReflectionPad2d(1)
    self.conv = nn.Conv2d(int(cin), int(cout), 3)

  def forward(self, x):
    return self.conv(self.pad(x))


class ConvBlock(nn.Module):

  def __init__(self, cin, cout):
    super().__init__()
    self.conv = Conv3x3(cin, cout)
    self.nonlin = nn.ELU()

  def forward(self, x):
    return self.nonlin(self.conv(x))


NUM_CH_ENC = (64, 256, 512, 1024, 2048)


def _unet_convs(widths):
  convs = OrderedDict()
  for i in range(4, -1, -1):
    cin = NUM_CH_ENC[-1] if i == 4 else widths[i + 1]
    convs[("upconv", i, 0)] = ConvBlock(cin, widths[i])
    cin = widths[i] + (NUM_CH_ENC[i - 1] if i > 0 else 0)
    convs[("upconv", i, 1)] = ConvBlock(cin, widths[i])
  return convs


def unet_level(convs, x, features, i):
  x = convs[("upconv", i, 0)](x)
  x = [F.interpolate(x, scale_factor=2, mode="nearest")]
  if i > 0:
    x += [features[i - 1]]
  return convs[("upconv", i, 1)](torch.cat(x, 1))


class ResnetDecoder(nn.Module):
  """Gaussian decoder: U-Net then a 1x1 conv to 23 channels, Flash3D's activations."""

  def __init__(self):
    super().__init__()
    self.convs = _unet_convs((32, 32, 64, 128, 256))
    self.decoder = nn.ModuleList(list(self.convs.values()))
    self.out = nn.Conv2d(32, 23, 1)

  def forward(self, features):
    x = features[-1]
    for i in range(4, -1, -1):
      x = unet_level(self.convs, x, features, i)
    offset, opacity, scaling, rotation, dc, rest = self.out(x).split([3, 1, 3, 4, 3, 9], 1)
    return {"gauss_offset": offset, "gauss_opacity": torch.sigmoid(opacity),
            "gauss_scaling": torch.exp(scaling) * 0.01,
            "gauss_rotation": F.normalize(rotation, dim=1),
            "gauss_features_dc": dc, "gauss_features_rest": rest}


class ResnetDepthDecoder(nn.Module):

  def __init__(self, n_out=1):
    super().__init__()
    self.convs = _unet_convs((16, 32, 64, 128, 256))
    self.convs[("outconv", 0)] = Conv3x3(16, n_out)
    self.decoder = nn.ModuleList(list(self.convs.values()))

  def forward(self, features):
    x = features[-1]
    for i in range(4, -1, -1):
      x = unet_level(self.convs, x, features, i)
    return torch.exp(torch.clamp(self.convs[("outconv", 0)](x), min=-10.0, max=6.0))


class UniDepthExtended(nn.Module):

  def __init__(self, layers=2):
    super().__init__()
    self.layers = layers
    self.encoder = ResnetEncoder()
    models = {"depth": ResnetDepthDecoder(layers - 1)}
    for i in range(layers):
      models[f"gauss_decoder_{i}"] = ResnetDecoder()
    self.models = nn.ModuleDict(models)

  def forward(self, image, depth):
    """image [1,3,H,W], depth [1,1,H,W] -> outputs per layer [L, C, H, W] (b = 1)."""
    features = self.encoder(torch.cat([image, depth / 20.0], 1))
    inc = self.models["depth"](features)  # [1, L-1, H, W]
    depths = torch.cumsum(torch.cat([depth, inc], 1), 1)  # [1, L, H, W]
    outs = [self.models[f"gauss_decoder_{i}"](features) for i in range(self.layers)]
    result = {k: torch.cat([o[k] for o in outs], 0) for k in outs[0]}
    result["depth"] = depths[0][:, None]
    return result


class BackprojectDepth(nn.Module):

  def __init__(self, batch, height, width, shift=0.5):
    super().__init__()
    xs, ys = np.meshgrid(range(width), range(height), indexing="xy")
    id_coords = torch.from_numpy(np.stack([xs, ys], 0).astype(np.float32))
    ones = torch.ones(batch, 1, height * width)
    pix = torch.stack([id_coords[0].view(-1), id_coords[1].view(-1)], 0)[None]
    pix = torch.cat([pix.repeat(batch, 1, 1) + shift, ones], 1)
    self.register_buffer("pix_coords", pix)
    self.register_buffer("id_coords", id_coords)
    self.register_buffer("ones", ones)


class GaussianPredictor(nn.Module):
  """Top level: state_dict() keys match `model_re10k_v2.pth["model"]` (no UniDepth)."""

  def __init__(self, layers=2):
    super().__init__()
    self.models = nn.ModuleDict({"unidepth_extended": UniDepthExtended(layers)})
    self.backproject_depth = nn.ModuleDict(
        {"0": BackprojectDepth(TRAIN_BATCH, TRAIN_HEIGHT, TRAIN_WIDTH)})

  def forward(self, image, depth, K):
    """Padded image/depth and padded K [3,3] -> outputs incl. means [L, 3, H*W]."""
    out = self.models["unidepth_extended"](image, depth)
    h, w = image.shape[2:]
    xs, ys = np.meshgrid(range(w), range(h), indexing="xy")
    pix = torch.from_numpy(np.stack([xs.reshape(-1) + 0.5, ys.reshape(-1) + 0.5,
                                     np.ones(h * w)], 0).astype(np.float32))
    rays = torch.linalg.inv(K) @ pix  # [3, HW]
    layers = out["depth"].shape[0]
    xyz = out["depth"].view(layers, 1, -1) * rays[None]
    out["means"] = xyz + out["gauss_offset"].view(layers, 3, -1)  # scaled_offset: false
    return out


def official_gaussians(model, image, depth, *, fx, fy, cx, cy, pad):
  """The Gaussians official Flash3D renders for one view, ALL of the padded grid.

  image [H, W, 3] in [0, 1] and depth [H, W] (metres) of the UNPADDED view (numpy), with
  H + 2 pad and W + 2 pad multiples of 32 (the official model asserts it); K of the
  unpadded view in pixels. As `datasets/re10k.py`: T.Pad(pad) fills the image with zeros,
  F.pad(mode="replicate") extends the precomputed depth, and the unprojection uses K_src
  with the principal point of the padded image, here cx + pad (the loader writes
  cx_n * (W + 2 pad), equal to it for a centred principal point; cx + pad is the exact
  shift). Then `compute_gauss_means` (rays at +0.5, offsets not scaled) and
  `render_images`' "(b n) c h w -> b (n h w) c" with n = layers: layer-major, row-major over
  the (H + 2 pad) x (W + 2 pad) grid. Returns numpy: xyz [N, 3], opacity [N], scaling [N, 3],
  rotation [N, 4] (w first), features_dc [N, 3], features_rest [N, 3, 3] ("(sh c)": SH
  coefficient 1..3, RGB), depth [N].
  """
  t_image = torch.from_numpy(np.asarray(image, np.float32)).permute(2, 0, 1)[None]
  t_depth = torch.from_numpy(np.asarray(depth, np.float32))[None, None]
  t_image = F.pad(t_image, (pad,) * 4)  # T.Pad: constant 0
  t_depth = F.pad(t_depth, (pad,) * 4, mode="replicate")
  K = torch.tensor([[fx, 0.0, cx + pad], [0.0, fy, cy + pad], [0.0, 0.0, 1.0]])
  with torch.no_grad():
    out = model(t_image, t_depth, K)
  rows = lambda t: t.permute(0, 2, 3, 1).reshape(-1, t.shape[1])  # [L, C, h, w] -> [L h w, C]
  return {
      "xyz": out["means"].permute(0, 2, 1).reshape(-1, 3).numpy(),
      "opacity": rows(out["gauss_opacity"])[:, 0].numpy(),
      "scaling": rows(out["gauss_scaling"]).numpy(),
      "rotation": rows(out["gauss_rotation"]).numpy(),
      "features_dc": rows(out["gauss_features_dc"]).numpy(),
      "features_rest": rows(out["gauss_features_rest"]).reshape(-1, 3, 3).numpy(),
      "depth": rows(out["depth"])[:, 0].numpy(),
  }


def randomise_(model, seed=0):
  """Random weights and batch-norm statistics (in place) that keep activations O(1)."""
  g = torch.Generator().manual_seed(seed)
  with torch.no_grad():
    for name, m in model.named_modules():
      if isinstance(m, nn.BatchNorm2d):
        m.weight.copy_(0.5 + torch.rand(m.weight.shape, generator=g))
        if name.endswith("bn3"):
          m.weight.mul_(0.2)
        m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=g))
        m.running_mean.copy_(0.1 * torch.randn(m.running_mean.shape, generator=g))
        m.running_var.copy_(0.5 + torch.rand(m.running_var.shape, generator=g))
        m.num_batches_tracked.fill_(1234)
      elif isinstance(m, (nn.Conv2d, nn.Linear)):
        fan_in = m.weight[0].numel()
        m.weight.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / fan_in) ** 0.5)
        if m.bias is not None:
          m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=g))
    # Small output convs keep depth increments inside the clamp and scales moderate.
    for name, m in model.named_modules():
      if name.endswith(".out") or name.endswith("decoder.10"):
        for p in m.parameters():
          p.mul_(0.1)
  return model
