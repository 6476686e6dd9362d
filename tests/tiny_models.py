"""Tiny randomly initialised models saved in the layouts the real-model backends load.

Nothing is downloaded: tokenizers are built here from a character vocabulary, models
from small configs with a fixed torch seed. Used by the backend tests and to time the
backends on CPU. Needs torch + transformers (+ diffusers for the inpainting pipelines).
"""

import string

__all__ = ["clip_tokenizer", "save_sd2_inpaint", "save_sdxl_inpaint", "save_llava",
           "save_depth_anything"]

_CHARS = string.ascii_lowercase + string.digits + string.punctuation


def clip_tokenizer():
  """A CLIPTokenizer over single characters: one token per non-space character."""
  from transformers import CLIPTokenizer  # pylint: disable=g-import-not-at-top
  vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
  for c in _CHARS:
    for token in (c, c + "</w>"):
      vocab[token] = len(vocab)
  return CLIPTokenizer(vocab=vocab, merges=[], model_max_length=77)


def _clip_text(cls, tok):
  import torch  # pylint: disable=g-import-not-at-top
  from transformers import CLIPTextConfig  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  return cls(CLIPTextConfig(
      vocab_size=len(tok), hidden_size=32, intermediate_size=37, num_hidden_layers=2,
      num_attention_heads=4, projection_dim=32, hidden_act="gelu",
      max_position_embeddings=77, bos_token_id=tok.bos_token_id,
      eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id))


def _vae():
  import torch  # pylint: disable=g-import-not-at-top
  from diffusers import AutoencoderKL  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  return AutoencoderKL(block_out_channels=(16, 32), in_channels=3, out_channels=3,
                       down_block_types=("DownEncoderBlock2D",) * 2,
                       up_block_types=("UpDecoderBlock2D",) * 2, latent_channels=4,
                       norm_num_groups=8, sample_size=64)


def _unet(**extra):
  import torch  # pylint: disable=g-import-not-at-top
  from diffusers import UNet2DConditionModel  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  kw = dict(block_out_channels=(16, 32), layers_per_block=1, sample_size=16, in_channels=9,
            out_channels=4, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=32,
            attention_head_dim=(2, 4), use_linear_projection=True, norm_num_groups=8)
  kw.update(extra)
  return UNet2DConditionModel(**kw)


def save_sd2_inpaint(path, *, in_channels=9):
  """A StableDiffusionInpaintPipeline folder (9-channel UNet, DDIM scheduler)."""
  from diffusers import DDIMScheduler  # pylint: disable=g-import-not-at-top
  from diffusers import StableDiffusionInpaintPipeline  # pylint: disable=g-import-not-at-top
  from transformers import CLIPTextModel  # pylint: disable=g-import-not-at-top
  tok = clip_tokenizer()
  pipe = StableDiffusionInpaintPipeline(
      vae=_vae(), text_encoder=_clip_text(CLIPTextModel, tok), tokenizer=tok,
      unet=_unet(in_channels=in_channels),
      scheduler=DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                              clip_sample=False, set_alpha_to_one=False, steps_offset=1),
      safety_checker=None, feature_extractor=None, requires_safety_checker=False)
  pipe.save_pretrained(str(path))
  return str(path)


def save_sdxl_inpaint(path):
  """A StableDiffusionXLInpaintPipeline folder: two CLIP encoders, text_time UNet."""
  from diffusers import EulerDiscreteScheduler  # pylint: disable=g-import-not-at-top
  from diffusers import StableDiffusionXLInpaintPipeline  # pylint: disable=g-import-not-at-top
  from transformers import CLIPTextModel  # pylint: disable=g-import-not-at-top
  from transformers import CLIPTextModelWithProjection  # pylint: disable=g-import-not-at-top
  tok = clip_tokenizer()
  # Cross-attention sees both encoders' hidden states concatenated (32 + 32); the added
  # embedding is 6 time ids x 8 + the pooled projection (32).
  unet = _unet(cross_attention_dim=64, addition_embed_type="text_time",
               addition_time_embed_dim=8, projection_class_embeddings_input_dim=6 * 8 + 32)
  pipe = StableDiffusionXLInpaintPipeline(
      vae=_vae(), text_encoder=_clip_text(CLIPTextModel, tok),
      text_encoder_2=_clip_text(CLIPTextModelWithProjection, tok), tokenizer=tok,
      tokenizer_2=clip_tokenizer(), unet=unet,
      scheduler=EulerDiscreteScheduler(beta_start=0.00085, beta_end=0.012,
                                       beta_schedule="scaled_linear", steps_offset=1,
                                       timestep_spacing="leading"),
      requires_aesthetics_score=False, force_zeros_for_empty_prompt=True)
  pipe.save_pretrained(str(path))
  return str(path)


_CHAT_TEMPLATE = (
    "{% for m in messages %}{{ m['role'] }}: {% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}<image>{% else %}{{ c['text'] }}{% endif %}{% endfor %}"
    "{{ '\\n' }}{% endfor %}{% if add_generation_prompt %}assistant: {% endif %}")


def save_llava(path):
  """A LLaVA folder: tiny CLIP vision tower + tiny Llama, character tokenizer, chat template."""
  import torch  # pylint: disable=g-import-not-at-top
  # pylint: disable=g-import-not-at-top
  import tokenizers
  import transformers as tr
  words = ["<unk>", "<s>", "</s>", "<pad>", "<image>"] + list(_CHARS + string.ascii_uppercase
                                                              + " \n")
  vocab = {w: i for i, w in enumerate(words)}
  backend = tokenizers.Tokenizer(tokenizers.models.WordLevel(vocab=vocab, unk_token="<unk>"))
  backend.pre_tokenizer = tokenizers.pre_tokenizers.Split(pattern="", behavior="isolated")
  backend.decoder = tokenizers.decoders.Fuse()
  tok = tr.PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>", bos_token="<s>",
                                eos_token="</s>", pad_token="<pad>",
                                additional_special_tokens=["<image>"])
  image_processor = tr.CLIPImageProcessor(size={"shortest_edge": 28},
                                       crop_size={"height": 28, "width": 28})
  # 'full' keeps CLIP's class token: (28 / 14)^2 patches + 1 image tokens.
  processor = tr.LlavaProcessor(image_processor=image_processor, tokenizer=tok, patch_size=14,
                             vision_feature_select_strategy="full",
                             num_additional_image_tokens=1, chat_template=_CHAT_TEMPLATE)
  torch.manual_seed(0)
  config = tr.LlavaConfig(
      vision_config=tr.CLIPVisionConfig(hidden_size=32, intermediate_size=37, num_hidden_layers=2,
                                     num_attention_heads=4, image_size=28, patch_size=14,
                                     projection_dim=32),
      text_config=tr.LlamaConfig(vocab_size=len(vocab), hidden_size=32, intermediate_size=64,
                              num_hidden_layers=2, num_attention_heads=4,
                              num_key_value_heads=2, max_position_embeddings=256,
                              bos_token_id=1, eos_token_id=2, pad_token_id=3),
      image_token_id=vocab["<image>"], vision_feature_select_strategy="full",
      vision_feature_layer=-1)
  tr.LlavaForConditionalGeneration(config).save_pretrained(str(path))
  processor.save_pretrained(str(path))
  return str(path)


def save_depth_anything(path, *, metric=True):
  """A Depth Anything folder (tiny DINOv2 backbone), metric (max 20 m) or relative."""
  import torch  # pylint: disable=g-import-not-at-top
  import transformers as tr  # pylint: disable=g-import-not-at-top
  backbone = tr.Dinov2Config(hidden_size=32, num_hidden_layers=4, num_attention_heads=4,
                          intermediate_size=64, patch_size=14, image_size=56,
                          out_features=["stage1", "stage2", "stage3", "stage4"],
                          reshape_hidden_states=False)
  torch.manual_seed(0)
  config = tr.DepthAnythingConfig(
      backbone_config=backbone, reassemble_hidden_size=32, patch_size=14,
      neck_hidden_sizes=[8, 16, 32, 32], fusion_hidden_size=16, head_hidden_size=8,
      reassemble_factors=[4, 2, 1, 0.5], max_depth=20,
      depth_estimation_type="metric" if metric else "relative")
  model = tr.DepthAnythingForDepthEstimation(config)
  # Transformers' N(0, 0.02) init shrinks the signal through the neck to ~1e-6, a flat
  # map; He init of the convolutions gives a depth map that varies with the image.
  with torch.no_grad():
    for module in list(model.neck.modules()) + list(model.head.modules()):
      if isinstance(module, torch.nn.Conv2d):
        torch.nn.init.kaiming_normal_(module.weight)
    model.head.conv3.weight.mul_(0.01)  # output logits of order 1
    model.head.conv3.bias.fill_(0.0 if metric else 2.0)
  model.save_pretrained(str(path))
  tr.DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=True,
                    ensure_multiple_of=14, resample=3, image_mean=[0.485, 0.456, 0.406],
                    image_std=[0.229, 0.224, 0.225]).save_pretrained(str(path))
  return str(path)
