"""The python blocks of docs/pipeline.md's "Extending fd_jax" section run as written.

Add a snippet to the docs by adding a ```python block to that section: it is found and
run here, in a fresh namespace and a temporary working folder, with the backend registries
restored afterwards (a snippet may `register` names)."""

import os
import re

import pytest

from fd_jax import backends

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC, SECTION = os.path.join(ROOT, "docs", "pipeline.md"), "## Extending fd_jax"


def _blocks() -> list[str]:
  text = open(DOC, encoding="utf-8").read()
  start = text.index(SECTION + "\n")
  end = text.find("\n## ", start + len(SECTION))
  section = text[start:end if end >= 0 else len(text)]
  return re.findall(r"^```python\n(.*?)^```$", section, flags=re.S | re.M)


def test_the_section_has_its_snippets():
  blocks = _blocks()
  assert len(blocks) >= 3, len(blocks)
  assert any("hosts=pipeline.Hosts(" in b for b in blocks)
  assert any("backends.register(" in b for b in blocks)
  assert any("callbacks=[" in b for b in blocks)
  assert any('backends.register("loss"' in b for b in blocks)
  assert any("poses=poses" in b for b in blocks)


@pytest.fixture
def restored_registries():
  from fd_jax.completion import stages  # pylint: disable=g-import-not-at-top,unused-import
  # (stages registers the predictors: saved before, they survive the restore)
  from fd_jax.completion import optimise  # pylint: disable=g-import-not-at-top,unused-import
  # (and losses / optimise register theirs)
  saved = {k: dict(backends.registered(k)) for k in backends.REGISTRY_KINDS}
  yield
  for k, table in saved.items():
    backends.registered(k).clear()
    backends.registered(k).update(table)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(_blocks())))
def test_snippet_runs(index, tmp_path, monkeypatch, restored_registries):
  monkeypatch.chdir(tmp_path)
  code = compile(_blocks()[index], f"{DOC} ({SECTION!r}, python block {index + 1})", "exec")
  exec(code, {"__name__": f"docs_snippet_{index}"})  # pylint: disable=exec-used
  assert os.path.isfile(os.path.join(tmp_path, "runs", os.listdir("runs")[0], "metrics.json"))
