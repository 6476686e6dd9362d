"""The package's architecture, checked: a declared layer order, no import cycles, no heavy
imports at import time, and every module importable in a fresh interpreter."""

import ast
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Lowest first. A module may import fd_jax modules of its own layer or a lower one (module
# names are matched by prefix; the first match wins).
LAYERS = (
    ("errors", ("fd_jax.errors", "fd_jax.progress", "fd_jax.allocator", "fd_jax.executor")),
    # Pure numerical helpers used across packages: image metrics and FID/KID (by the
    # pipeline's outputs and the evaluation), the evaluation's file layout, robust depth
    # alignment (by the learned-depth backend and the completion loop).
    ("pure", ("fd_jax.evaluation.metrics", "fd_jax.evaluation.distribution_metrics",
              "fd_jax.evaluation.layout", "fd_jax.completion.align")),
    ("splatting", ("fd_jax.splatting",)),  # gaussians, camera, sh, rasterizer, ply, ...
    ("data", ("fd_jax.data",)),  # readers, writers, workdir, inputs, replica, synthetic
    ("backends", ("fd_jax.backends",)),
    ("completion", ("fd_jax.completion",)),
    ("evaluation", ("fd_jax.evaluation",)),
    ("viewer", ("fd_jax.viewer",)),
    ("programs", ("fd_jax.cli",)),
    ("api", ("fd_jax",)),  # fd_jax/__init__.py: the public API
)
HEAVY = ("torch", "diffusers", "transformers", "accelerate", "patchmatch", "viser", "ray",
         "playwright", "skimage", "scipy")


def _modules():
  out = {}
  for dirpath, _, files in os.walk(os.path.join(ROOT, "fd_jax")):
    for f in files:
      if f.endswith(".py"):
        rel = os.path.relpath(os.path.join(dirpath, f), ROOT)[:-3].replace(os.sep, ".")
        out[rel[:-len(".__init__")] if rel.endswith(".__init__") else rel] = os.path.join(
            dirpath, f)
  return out


def _layer(module):
  for i, (_, prefixes) in enumerate(LAYERS):
    if any(module == p or module.startswith(p + ".") for p in prefixes):
      return i
  raise AssertionError(f"{module} is in no declared layer; add it to LAYERS")


def _imports(path, module, modules=()):
  """Every fd_jax module this file imports, at any depth (lazy imports inside functions
  too). `from package import module` counts as importing the module, not the package's
  __init__ (the package's __init__s hold docstrings and re-exports only); the root
  package `fd_jax` is imported before any of its modules and is not counted."""
  tree = ast.parse(open(path, encoding="utf-8").read())
  package = module if path.endswith("__init__.py") else module.rpartition(".")[0]
  out = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      out |= {a.name for a in node.names}
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1]
                        + ([base] if base else []))
      subs = {f"{base}.{a.name}" for a in node.names} & set(modules)
      out |= subs or {base}
  return out - {"fd_jax"}


def _graph():
  mods = _modules()
  return {m: {i for i in _imports(p, m, mods) if i in mods and i != m}
          for m, p in mods.items()}


def test_every_module_is_in_a_layer_and_imports_only_down():
  bad = []
  for m, deps in _graph().items():
    for d in deps:
      if m.startswith(d + ".") and d != "fd_jax":
        continue  # a module may import its own package's __init__
      if _layer(d) > _layer(m):
        bad.append(f"{m} ({LAYERS[_layer(m)][0]}) imports {d} ({LAYERS[_layer(d)][0]})")
  assert not bad, "\n".join(sorted(bad))


def test_no_import_cycles():
  graph = _graph()
  state = {}

  def visit(m, stack):
    state[m] = "open"
    for d in sorted(graph[m]):
      if m.startswith(d + "."):
        continue  # a package's __init__ is imported before its submodules anyway
      if state.get(d) == "open":
        raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
      if d not in state:
        visit(d, stack + [d])
    state[m] = "done"

  for m in sorted(graph):
    if m not in state:
      visit(m, [m])


def test_library_never_imports_programs_configs_or_tests():
  for m, path in _modules().items():
    for i in _imports(path, m, ()):
      assert i.split(".")[0] not in ("experiments", "benchmarks", "configs", "tests"), (m, i)


@pytest.mark.parametrize("target", ["fd_jax", "all"])
def test_fresh_interpreter_imports_without_heavy_packages(target):
  names = ["fd_jax"] if target == "fd_jax" else sorted(_modules())
  code = ("import importlib, sys\n"
          f"for n in {names!r}:\n  importlib.import_module(n)\n"
          f"print(','.join(h for h in {HEAVY!r} if h in sys.modules))\n")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       check=False)
  assert out.returncode == 0, out.stderr[-2000:]
  assert out.stdout.strip() == "", f"imported at import time: {out.stdout.strip()}"


def test_public_api():
  import fd_jax  # pylint: disable=g-import-not-at-top
  for name in ("rasterize", "render", "plan_capacity", "GaussianScene", "Camera", "read_ply",
               "write_ply", "Capacity", "RasterOutput"):
    assert name in fd_jax.__all__ and getattr(fd_jax, name) is not None, name
  assert callable(fd_jax.render)  # the function; the subpackage is fd_jax.splatting
