"""The `transformers_vlm` captioner: a local image-text-to-text model describes I0.

  image [H, W, 3] float32 in [0, 1] -> caption str (one line, whitespace collapsed).

The folder holds a model that `AutoModelForImageTextToText` and `AutoProcessor` load
(e.g. Llama 3.2 Vision Instruct, LLaVA, Qwen2-VL): config.json, weights, the
processor/tokenizer files and a chat template. The user turn is the image followed by
`caption.question` plus a style suffix: 'short' asks for one sentence (it becomes the
inpainting prompt, and CLIP text encoders read 77 tokens), 'long' for a detailed
paragraph. Decoding is greedy at temperature 0; above 0 it samples from a torch RNG
seeded with `config.seed` inside `torch.random.fork_rng`, so the global RNG is untouched
and a run is reproducible. The pipeline writes the caption to the workdir (caption.txt).
torch and transformers are imported on first use (the [vlm] extra).
"""

from __future__ import annotations

import logging
import os
import re

import numpy as np

from fd_jax.backends import torch_device
from fd_jax.errors import UserError

__all__ = ["STYLES", "build_question", "clean_caption", "VLMCaptioner", "make_vlm"]

STYLES = {
    "short": " Answer in one short sentence.",
    "long": " Describe the layout, the objects, their materials and the lighting in a few "
            "sentences.",
}


def build_question(question: str, style: str) -> str:
  """The user text: `question` followed by the suffix of `style` ('short' or 'long')."""
  if style not in STYLES:
    raise UserError(f"unknown caption.style {style!r}; use {' or '.join(STYLES)}")
  question = str(question).strip()
  if not question:
    raise UserError("caption.question is empty; e.g. --config.caption.question='Describe "
                    "the scene briefly.'")
  return question + STYLES[style]


def clean_caption(text: str) -> str:
  """One line: whitespace collapsed, surrounding quotes and a 'Caption:' label removed."""
  text = re.sub(r"\s+", " ", str(text)).strip()
  text = re.sub(r"^(caption|answer|assistant)\s*:\s*", "", text, flags=re.IGNORECASE)
  return text.strip().strip("\"'").strip()


class VLMCaptioner:
  """A transformers image-text-to-text model behind the `Captioner` protocol."""

  def __init__(self, *, model_path: str, question: str, style: str, temperature: float,
               max_new_tokens: int, dtype: str, device: str, seed: int, fallback: str):
    self.question = build_question(question, style)
    if not float(temperature) >= 0:
      raise UserError(f"caption.temperature must be >= 0, got {temperature}")
    if int(max_new_tokens) < 1:
      raise UserError(f"caption.max_new_tokens must be >= 1, got {max_new_tokens}")
    self.temperature = float(temperature)
    self.max_new_tokens = int(max_new_tokens)
    self.seed = int(seed)
    self.fallback = str(fallback)
    self.device = torch_device.resolve_device(device, what="caption")
    self.dtype = torch_device.resolve_dtype(dtype, self.device, what="caption")
    path = torch_device.check_model_dir(model_path, what="caption.model_path",
                                        example="meta-llama/Llama-3.2-11B-Vision-Instruct")
    self.path = path
    self.processor, self.model = _load(path, self.dtype, self.device)
    if not getattr(self.processor, "chat_template", None):
      raise UserError(f"the processor in {path} has no chat template (chat_template.jinja or "
                      "chat_template.json); use an instruction-tuned checkpoint")

  def __call__(self, image, *, image_name=""):
    import torch  # pylint: disable=g-import-not-at-top
    from PIL import Image  # pylint: disable=g-import-not-at-top
    del image_name
    image = np.asarray(image, np.float32)
    pil = Image.fromarray((np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
    messages = [{"role": "user", "content": [{"type": "image"},
                                             {"type": "text", "text": self.question}]}]
    text = self.processor.apply_chat_template(messages, add_generation_prompt=True,
                                              tokenize=False)
    inputs = self.processor(images=[pil], text=[text], return_tensors="pt")
    inputs = {k: (v.to(self.device, self.dtype) if torch.is_floating_point(v)
                  else v.to(self.device)) if torch.is_tensor(v) else v
              for k, v in inputs.items()}
    sample = self.temperature > 0
    gen = dict(max_new_tokens=self.max_new_tokens, do_sample=sample)
    if sample:
      gen["temperature"] = self.temperature
    else:  # greedy: drop sampling settings a checkpoint's generation_config may carry
      gen.update(temperature=None, top_p=None, top_k=None)
    tokenizer = getattr(self.processor, "tokenizer", self.processor)
    if getattr(tokenizer, "pad_token_id", None) is None:
      gen["pad_token_id"] = tokenizer.eos_token_id
    devices = [self.device] if self.device.startswith("cuda") else []
    with torch.random.fork_rng(devices=devices), torch.inference_mode():
      torch.manual_seed(self.seed)
      out = self.model.generate(**inputs, **gen)
    new_tokens = out[0, inputs["input_ids"].shape[1]:]
    caption = clean_caption(tokenizer.decode(new_tokens, skip_special_tokens=True))
    if not caption:
      logging.warning("the captioner in %s returned an empty caption; using "
                      "caption.prompt %r", self.path, self.fallback)
      return self.fallback
    return caption


def _load(path, dtype, device):
  from transformers import (
    AutoModelForImageTextToText,  # pylint: disable=g-import-not-at-top
    AutoProcessor,  # pylint: disable=g-import-not-at-top
  )
  processor, model = torch_device.load_pretrained(
      path, what="an image-text-to-text model", processor_cls=AutoProcessor,
      model_cls=AutoModelForImageTextToText, dtype=dtype)
  if not hasattr(processor, "apply_chat_template") or not hasattr(processor, "tokenizer"):
    raise UserError(f"{path} has no multimodal processor (processor_config.json / "
                    f"preprocessor_config.json + tokenizer); found {type(processor).__name__}")
  model = model.to(device).eval()
  logging.info("caption: %s from %s on %s (%s)", type(model).__name__,
               os.path.basename(path), device, dtype)
  return processor, model


def make_vlm(config) -> VLMCaptioner:
  """The `transformers_vlm` backend from `config.caption`."""
  c = config.caption
  return VLMCaptioner(model_path=c.model_path, question=c.question, style=c.style,
                      temperature=c.temperature, max_new_tokens=c.max_new_tokens,
                      dtype=c.dtype, device=c.device, seed=config.seed, fallback=c.prompt)
