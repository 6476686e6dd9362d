"""Stable Diffusion inpainting backends (`sd2_inpaint`, `sdxl_inpaint`), from a local folder.

  image [H, W, 3] float32 in [0, 1]; mask [H, W] bool, True = pixel to INPAINT;
  returns [H, W, 3] float32 in [0, 1] at the render size H x W.

Per call (`DiffusionInpainter.__call__`):
  1. The model mask is `mask` dilated by `mask_dilate_px` (render pixels), so that hole
     pixels sharing a latent cell with known ones are fully masked and the model
     repaints a thin band around the hole rather than continuing its dark rim.
  2. Image and model mask are resized to a working size that keeps the aspect ratio,
     has sides that are multiples of 8 (and of the VAE's downsampling), and about
     `work_pixels` pixels (0 = the model's native area: 512^2 for SD2, 1024^2 for SDXL).
     Hole pixels are prefilled with OpenCV Telea so that `strength` < 1 starts from
     plausible colours instead of black.
  3. The diffusers pipeline runs with a torch.Generator seeded from the run key.
  4. The result is resized back to H x W and composited: weight 1 on `mask`, a linear
     ramp over `mask_feather_px` pixels outside it, 0 beyond. Pixels farther than
     `mask_feather_px` from the hole are the input's, bit for bit (with the default
     feather of 0 that is every pixel where `mask` is False).
Prompts longer than the text encoders' window (77 CLIP tokens) are cut explicitly by
`truncate_prompt`, with a warning that shows the kept text.

The numpy helpers (`work_size`, `dilate`, `composite_weight`, `composite`) need no
torch; the pipeline classes are imported on first use (the [diffusion] extra).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re

import cv2
import numpy as np

from fd_jax import backends
from fd_jax.backends import torch_device
from fd_jax.errors import UserError

__all__ = [
    "work_size",
    "dilate",
    "composite_weight",
    "composite",
    "truncate_prompt",
    "check_diffusers_dir",
    "DiffusionInpainter",
    "make_sd2",
    "make_sdxl",
]

_KINDS = {
    "sd2": dict(pipeline="StableDiffusionInpaintPipeline", backend="sd2_inpaint",
                example="stabilityai/stable-diffusion-2-inpainting"),
    "sdxl": dict(pipeline="StableDiffusionXLInpaintPipeline", backend="sdxl_inpaint",
                 example="diffusers/stable-diffusion-xl-1.0-inpainting-0.1"),
}
_MODEL_COMPONENTS = ("unet", "vae", "text_encoder", "text_encoder_2")


# --- numpy helpers --------------------------------------------------------------------


def work_size(height: int, width: int, *, pixels: int, multiple: int = 8) -> tuple[int, int]:
  """(h, w) with about `pixels` pixels, the aspect of height x width, sides % multiple == 0."""
  if height <= 0 or width <= 0 or pixels <= 0:
    raise ValueError(f"need positive sizes, got {height}x{width} and {pixels} pixels")
  scale = math.sqrt(pixels / (height * width))
  h = max(multiple, int(round(height * scale / multiple)) * multiple)
  w = max(multiple, int(round(width * scale / multiple)) * multiple)
  return h, w


def dilate(mask: np.ndarray, px: int) -> np.ndarray:
  """`mask` grown by `px` pixels (a disc), bool."""
  mask = np.asarray(mask, bool)
  if px <= 0 or not mask.any():
    return mask.copy()
  kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
  return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def composite_weight(mask: np.ndarray, feather_px: int) -> np.ndarray:
  """[H, W] float32 weight of the generated image: 1 on `mask`, ramp to 0 over feather_px.

  A pixel at Euclidean distance d (pixels) from the nearest mask pixel gets
  max(0, 1 - d / (feather_px + 1)); so every pixel with d > feather_px gets exactly 0.
  """
  mask = np.asarray(mask, bool)
  if feather_px <= 0 or not mask.any() or mask.all():
    return mask.astype(np.float32)
  dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
  w = np.clip(1.0 - dist / (feather_px + 1.0), 0.0, 1.0).astype(np.float32)
  return np.where(mask, 1.0, np.where(dist > feather_px, 0.0, w)).astype(np.float32)


def composite(image: np.ndarray, generated: np.ndarray, weight: np.ndarray) -> np.ndarray:
  """image where weight == 0 (exactly), generated where 1, the linear blend between."""
  w = weight[..., None]
  blend = (1.0 - w) * image + w * generated
  return np.where(w > 0, blend, image).astype(np.float32)


def truncate_prompt(prompt: str, tokenizers, *, limit: int, what: str = "inpaint prompt"):
  """`prompt` cut to fit `limit` tokens (BOS and EOS included) of every tokenizer.

  Logs a warning with the kept and the dropped text when it cuts. `tokenizers` are
  Hugging Face tokenizers (callable, with `decode`).
  """
  room = limit - 2  # BOS and EOS
  kept = prompt
  cut = False
  for tok in tokenizers:
    ids = _encode(tok, kept)
    n = room
    while len(ids) > room and n > 0:  # decode + encode need not round-trip: shrink to fit
      cut = True
      kept = tok.decode(ids[:n], skip_special_tokens=True).strip()
      ids = _encode(tok, kept)
      n -= 1
  if cut:
    n = max(len(_encode(t, prompt)) for t in tokenizers)
    logging.warning("%s has %d tokens but the text encoder takes %d (with BOS/EOS): "
                    "keeping %r; dropped the rest of %r", what, n, limit, kept, prompt)
  return kept


def _encode(tok, text):
  return tok(text, add_special_tokens=False, truncation=False)["input_ids"]


# --- the model folder -----------------------------------------------------------------


def check_diffusers_dir(path: str, kind: str) -> dict:
  """Validates a diffusers pipeline folder for `kind` ('sd2'/'sdxl').

  Returns {'path', 'class_name', 'variant', 'in_channels'}; raises UserError naming
  what is missing or the backend that fits the folder.
  """
  spec = _KINDS[kind]
  what = "inpaint.model_path"
  path = torch_device.check_model_dir(path, what=what, needs_weights=False,
                                      required=("model_index.json",), example=spec["example"])
  try:
    with open(os.path.join(path, "model_index.json"), encoding="utf-8") as f:
      index = json.load(f)
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise UserError(f"{path}/model_index.json is not valid JSON: {e}") from None
  class_name = str(index.get("_class_name", ""))
  is_xl = "XL" in class_name
  if kind == "sd2" and is_xl:
    raise UserError(f"{path} holds a {class_name}; use --config.inpaint.backend=sdxl_inpaint")
  if kind == "sdxl" and not is_xl:
    raise UserError(f"{path} holds a {class_name or 'pipeline without _class_name'}, not "
                    "an SDXL pipeline; use --config.inpaint.backend=sd2_inpaint")
  if "StableDiffusion" not in class_name:
    raise UserError(f"{path} holds a {class_name or 'pipeline without _class_name'}; "
                    f"inpaint.backend={spec['backend']} needs a {spec['pipeline']} folder")
  required = {"unet", "vae", "text_encoder_2" if kind == "sdxl" else "text_encoder"}
  variants = set()
  for name in _MODEL_COMPONENTS:
    entry = index.get(name)
    if not (isinstance(entry, list) and entry and entry[0] is not None):
      if name in required:
        raise UserError(f"{path}/model_index.json lists no {name}; it is not a complete "
                        f"{spec['pipeline']} folder")
      continue
    sub = os.path.join(path, name)
    torch_device.check_model_dir(sub, what=what, needs_weights=False)
    found = {_weight_variant(os.path.basename(w)) for w in torch_device.find_weights(sub)}
    if not found:
      raise UserError(f"{sub} has no weights (*.safetensors or *.bin); the download is "
                      "incomplete")
    if None not in found:  # only variant files such as diffusion_pytorch_model.fp16.safetensors
      variants.update(found)
  for name in ("tokenizer", "tokenizer_2", "scheduler"):
    entry = index.get(name)
    if isinstance(entry, list) and entry and entry[0] is not None:
      if not os.path.isdir(os.path.join(path, name)):
        raise UserError(f"{path} has no {name}/ folder that model_index.json lists")
  if len(variants) > 1:
    raise UserError(f"{path}: components have only weight variants {sorted(variants)}; "
                    "keep one variant (e.g. all fp16) or the full-precision files")
  with open(os.path.join(path, "unet", "config.json"), encoding="utf-8") as f:
    in_channels = int(json.load(f).get("in_channels", 4))
  if in_channels not in (4, 9):
    raise UserError(f"{path}/unet has {in_channels} input channels; an inpainting UNet has 9")
  if in_channels == 4:
    logging.warning("%s has a 4-channel (text-to-image) UNet, not an inpainting one: the hole "
                    "is filled by latent blending, which matches the context poorly", path)
  return dict(path=path, class_name=class_name, variant=variants.pop() if variants else None,
              in_channels=in_channels)


def _weight_variant(filename: str):
  """'fp16' for 'x.fp16.safetensors' (or its shards / index), None for plain weights."""
  for suffix in (".safetensors.index.json", ".bin.index.json", ".safetensors", ".bin"):
    if filename.endswith(suffix):
      stem = re.sub(r"-\d+-of-\d+$", "", filename[:-len(suffix)])
      return stem.rsplit(".", 1)[1] if "." in stem else None
  return None


# --- the backend ----------------------------------------------------------------------


class DiffusionInpainter:
  """A diffusers SD2 / SDXL inpainting pipeline behind the `Inpainter` protocol."""

  def __init__(self, *, kind: str, model_path: str, strength: float, steps: int,
               guidance_scale: float, negative_prompt: str, dtype: str, device: str,
               work_pixels: int, mask_dilate_px: int, mask_feather_px: int):
    if kind not in _KINDS:
      raise ValueError(f"unknown kind {kind!r}")
    if not 0.0 < float(strength) <= 1.0:
      raise UserError(f"inpaint.strength must be in (0, 1], got {strength}")
    if int(steps) < 1 or int(int(steps) * float(strength)) < 1:
      raise UserError(f"inpaint.steps={steps} with strength {strength} runs no denoising "
                      "step; need steps * strength >= 1")
    if int(work_pixels) < 0 or int(mask_dilate_px) < 0 or int(mask_feather_px) < 0:
      raise UserError("inpaint.work_pixels, mask_dilate_px and mask_feather_px must be >= 0")
    self.kind = kind
    self.strength = float(strength)
    self.steps = int(steps)
    self.guidance_scale = float(guidance_scale)
    self.negative_prompt = str(negative_prompt)
    self.mask_dilate_px = int(mask_dilate_px)
    self.mask_feather_px = int(mask_feather_px)
    self.device = torch_device.resolve_device(device, what="inpaint")
    self.dtype = torch_device.resolve_dtype(dtype, self.device, what="inpaint")
    info = check_diffusers_dir(model_path, kind)
    self.pipe = _load_pipeline(kind, info, self.dtype, self.device)
    self.vae_scale = int(getattr(self.pipe, "vae_scale_factor", 8))
    self.multiple = math.lcm(8, self.vae_scale)
    native = int(self.pipe.unet.config.sample_size) * self.vae_scale
    self.work_pixels = int(work_pixels) or native * native
    self.tokenizers = [t for t in (self.pipe.tokenizer, getattr(self.pipe, "tokenizer_2", None))
                       if t is not None]
    encoders = [e for e in (self.pipe.text_encoder, getattr(self.pipe, "text_encoder_2", None))
                if e is not None]
    self.token_limit = min([int(t.model_max_length) for t in self.tokenizers] +
                           [int(e.config.max_position_embeddings) for e in encoders])
    logging.info("inpaint: %s from %s on %s (%s), working area %d px", info["class_name"],
                 info["path"], self.device, self.dtype, self.work_pixels)

  def __call__(self, image, mask, *, prompt: str, seed: int):
    import torch  # pylint: disable=g-import-not-at-top
    image, mask = backends.inpaint_arguments(image, mask)
    if not mask.any():
      return image.copy()
    h, w = mask.shape
    model_mask = dilate(mask, self.mask_dilate_px)
    wh, ww = work_size(h, w, pixels=self.work_pixels, multiple=self.multiple)
    start = _prefill(image, model_mask)
    up = cv2.INTER_AREA if wh * ww < h * w else cv2.INTER_CUBIC
    start_w = np.clip(cv2.resize(start, (ww, wh), interpolation=up), 0.0, 1.0)
    mask_w = cv2.resize(model_mask.astype(np.float32), (ww, wh), interpolation=cv2.INTER_AREA)
    mask_w = (mask_w > 0).astype(np.float32)  # any coverage: inpaint the whole cell
    kwargs = dict(
        prompt=truncate_prompt(str(prompt), self.tokenizers, limit=self.token_limit),
        negative_prompt=(truncate_prompt(self.negative_prompt, self.tokenizers,
                                         limit=self.token_limit, what="inpaint negative prompt")
                         if self.negative_prompt else None),
        image=start_w[None], mask_image=mask_w[None, ..., None], height=wh, width=ww,
        strength=self.strength, num_inference_steps=self.steps,
        guidance_scale=self.guidance_scale, output_type="np",
        generator=torch_device.torch_generator(seed, self.device))
    with torch.inference_mode():
      out = self.pipe(**kwargs).images[0]
    out = np.asarray(out, np.float32)
    if not np.isfinite(out).all():
      raise RuntimeError(f"the {self.kind} pipeline returned NaN/inf pixels (dtype "
                         f"{self.dtype}); use --config.inpaint.dtype=float32 (the SDXL VAE "
                         "overflows in float16)")
    down = cv2.INTER_AREA if h * w < wh * ww else cv2.INTER_CUBIC
    out = np.clip(cv2.resize(out, (w, h), interpolation=down), 0.0, 1.0)
    return composite(image, out, composite_weight(mask, self.mask_feather_px))


def _prefill(image, mask):
  """Hole pixels filled by OpenCV Telea (the start image for strength < 1)."""
  if mask.all():
    return np.full(image.shape, 0.5, np.float32)
  u8 = (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
  filled = cv2.inpaint(u8, mask.astype(np.uint8) * 255, 5, cv2.INPAINT_TELEA)
  return np.where(mask[..., None], filled.astype(np.float32) / 255.0, image).astype(np.float32)


def _load_pipeline(kind, info, dtype, device):
  import diffusers  # pylint: disable=g-import-not-at-top
  cls = getattr(diffusers, _KINDS[kind]["pipeline"])
  kwargs = dict(dtype=dtype, local_files_only=True)
  if info["variant"]:
    kwargs["variant"] = info["variant"]
  if kind == "sd2":
    kwargs.update(safety_checker=None, requires_safety_checker=False)
  try:
    with torch_device.offline_hub():
      pipe = cls.from_pretrained(info["path"], **kwargs)
  except (OSError, ValueError) as e:
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    raise UserError(f"cannot load {_KINDS[kind]['pipeline']} from {info['path']}: "
                    f"{first}") from None
  pipe = pipe.to(device)
  pipe.set_progress_bar_config(disable=True)
  return pipe


def _make(kind, c):
  i = c.inpaint
  return DiffusionInpainter(
      kind=kind, model_path=i.model_path, strength=i.strength, steps=i.steps,
      guidance_scale=i.guidance_scale, negative_prompt=i.negative_prompt, dtype=i.dtype,
      device=i.device, work_pixels=i.work_pixels, mask_dilate_px=i.mask_dilate_px,
      mask_feather_px=i.mask_feather_px)


def make_sd2(config) -> DiffusionInpainter:
  """The `sd2_inpaint` backend from `config.inpaint`."""
  return _make("sd2", config)


def make_sdxl(config) -> DiffusionInpainter:
  """The `sdxl_inpaint` backend from `config.inpaint`."""
  return _make("sdxl", config)
