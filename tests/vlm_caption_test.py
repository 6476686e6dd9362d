"""Tests for fd_jax.backends.vlm_caption: a tiny LLaVA built locally stands in for a real VLM.

The prompt helpers run everywhere; the model tests need the [vlm] extra.
"""

import os
import sys

import numpy as np
import pytest

from configs import default
from fd_jax import backends
from fd_jax.backends import vlm_caption as vc
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXTRA = "needs the [vlm] extra: pip install -e '.[vlm]'"


def _image(seed=0):
  return np.random.default_rng(seed).uniform(size=(72, 128, 3)).astype(np.float32)


def test_question_styles():
  assert vc.build_question("Describe the scene briefly.", "short").startswith(
      "Describe the scene briefly. Answer in one short sentence")
  assert "lighting" in vc.build_question("What is this?", "long")
  with pytest.raises(UserError, match="unknown caption.style 'medium'"):
    vc.build_question("x", "medium")
  with pytest.raises(UserError, match="caption.question is empty"):
    vc.build_question("  ", "short")


def test_clean_caption():
  assert vc.clean_caption('  Caption: "A cosy\n bedroom  with a bed." ') == (
      "A cosy bedroom with a bed.")
  assert vc.clean_caption("\n\n") == ""


def test_missing_extra_is_a_user_error_naming_it(monkeypatch):
  monkeypatch.setitem(sys.modules, "transformers", None)
  c = default.get_config("smoke")
  with pytest.raises(UserError, match=r"caption.backend=transformers_vlm needs the \[vlm\] extra"):
    backends.make_backend(backends.CAPTIONERS, "caption", "transformers_vlm", c)


@pytest.fixture(scope="module")
def llava(tmp_path_factory):
  pytest.importorskip("torch", reason=EXTRA)
  pytest.importorskip("transformers", reason=EXTRA)
  import tiny_models  # pylint: disable=g-import-not-at-top
  return tiny_models.save_llava(tmp_path_factory.mktemp("vlm") / "llava")


def _config(path, **caption):
  c = default.get_config("smoke")
  c.caption.backend = "transformers_vlm"
  c.caption.model_path = str(path)
  c.caption.device = "cpu"
  c.caption.max_new_tokens = 12
  for k, v in caption.items():
    setattr(c.caption, k, v)
  return c


def _make(path, **caption):
  return backends.make_backend(backends.CAPTIONERS, "caption", "transformers_vlm",
                               _config(path, **caption))


def test_caption_is_generated_text_from_the_image(llava):
  cap = _make(llava)
  a = cap(_image(0), image_name="x.png")
  assert isinstance(a, str) and a and "\n" not in a
  assert a == cap(_image(0))  # greedy: deterministic
  # The image reaches the model: other pixels give another answer (random weights).
  others = {cap(_image(s)) for s in range(1, 6)}
  assert others - {a}


def test_question_and_style_change_the_prompt(llava):
  cap = _make(llava)
  short = cap(_image())
  cap_long = _make(llava, style="long")
  assert cap_long.question.endswith(vc.STYLES["long"])
  cap_q = _make(llava, question="What colour are the walls?")
  assert {cap_long(_image()), cap_q(_image())} - {short}


def test_max_new_tokens_bounds_the_caption(llava):
  cap = _make(llava, max_new_tokens=3)
  # The tiny tokenizer has one token per character.
  assert 0 < len(cap(_image())) <= 3


def test_sampling_is_seeded(llava):
  a = _make(llava, temperature=1.5)
  b = _make(llava, temperature=1.5)
  assert a(_image()) == b(_image())
  c = _config(llava, temperature=1.5)
  c.seed = 7
  d = backends.make_backend(backends.CAPTIONERS, "caption", "transformers_vlm", c)
  assert d(_image()) != a(_image())  # another seed, another sample


def test_errors(llava, tmp_path):
  with pytest.raises(UserError, match="--config.caption.model_path=DIR is required"):
    _make("")
  with pytest.raises(UserError, match="has no config.json"):
    _make(tmp_path)
  (tmp_path / "config.json").write_text(open(os.path.join(llava, "config.json")).read())
  with pytest.raises(UserError, match="has no weights"):
    _make(tmp_path)
  with pytest.raises(UserError, match="unknown caption.dtype"):
    _make(llava, dtype="int3")
  with pytest.raises(UserError, match="caption.temperature must be >= 0"):
    _make(llava, temperature=-1.0)
