"""The declared dependency floors are the ones CI tests (.ci/floor.txt)."""

import os
import re
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _floors():
  with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
    project = tomllib.load(f)["project"]
  out = {}
  for req in project["dependencies"] + project["optional-dependencies"]["test"]:
    m = re.fullmatch(r"([A-Za-z0-9_.-]+)>=([0-9.]+)", req.replace(" ", ""))
    assert m, f"{req!r}: core and test requirements are written NAME>=FLOOR"
    out[m.group(1).lower().replace("_", "-")] = m.group(2)
  return out


def _pins():
  out = {}
  with open(os.path.join(ROOT, ".ci", "floor.txt"), encoding="utf-8") as f:
    for line in f:
      line = line.split("#")[0].strip()
      if line:
        name, _, version = line.partition("==")
        out[name.lower().replace("_", "-")] = version
  return out


def test_every_floor_is_pinned_in_the_floor_environment():
  pins = _pins()
  for name, floor in _floors().items():
    assert pins.get(name) == floor, f"{name}: pyproject floor {floor}, .ci/floor.txt {pins.get(name)}"
  assert pins["jaxlib"] == pins["jax"]
