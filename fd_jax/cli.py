"""The absl-main wrapper every program in experiments/ and benchmarks/ uses.

  A user's slip (an unknown or mistyped config key, a value of the wrong type, a missing
  flag, a config file that does not exist, bad input data, an unwritable workdir) ends
  the program with ONE line `error: ...` on stderr and exit status 2, before any work
  where possible; bugs keep their traceback. Configs are found relative to the
  repository (the program file), never the working directory:

    ROOT = cli.repo_root(__file__)        # the repo root, put on sys.path (configs/)
    _CONFIG = cli.define_config("configs/default.py")
    _WORKDIR = cli.define_workdir()
    def main(argv):
      cli.no_extra_args(argv)
      cli.check_workdir(_WORKDIR.value)
      pipeline.run(_CONFIG.value, _WORKDIR.value)
    if __name__ == "__main__":
      cli.run(main)

  A relative `--config configs/x.py:variant` is taken relative to the working directory
  when that file exists there, else relative to the repository root.
"""

from __future__ import annotations

import logging
import os
import re
import sys

from absl import app, flags
from ml_collections import config_flags

from fd_jax import allocator
from fd_jax.data import workdir as workdir_lib
from fd_jax.errors import UserError

__all__ = ["repo_root", "define_config", "define_workdir", "define_overwrite", "run", "fail",
           "one_line", "no_extra_args", "check_workdir", "check_output_file", "prepare_workdir"]

_ROOT: list[str] = []  # the repository root, once repo_root() has run
_CONFIG_FLAGS: dict[str, str] = {}  # config flag name -> the file it loads


def fail(message: str, code: int = 2):
  """Prints `error: message` (one line) on stderr and exits with `code`."""
  text = " ".join(str(message).split()) or "unknown error"
  print(f"error: {text}", file=sys.stderr, flush=True)
  sys.exit(code)


def one_line(error: BaseException) -> str:
  """A one-line message for `error`, keeping ml_collections' "Did you mean" hint and
  the last line of a traceback that a config file's loader embedded in its message."""
  if isinstance(error, (KeyError, AttributeError)) and error.args:
    if isinstance(error.args[0], BaseException):  # AttributeError(KeyError(...))
      return one_line(error.args[0])
    text = str(error.args[0])
    inner = re.match(r"^'(.*)'$", text, re.S)  # KeyError('\'iter\'\nDid you mean ...')
    text = inner.group(1) if inner else text
  else:
    text = str(error)
  lines = [line.strip() for line in text.splitlines() if line.strip()]
  if any(line.startswith("Traceback (most recent call last)") for line in lines):
    head = lines[0].replace("Error whilst parsing config file:", "").strip().rstrip(":")
    last = re.sub(r"^[A-Za-z_.]*(Error|Exception): ", "", lines[-1])
    return f"{head}: {last}" if head else last
  return "; ".join(lines) or type(error).__name__


def repo_root(program_file: str) -> str:
  """The repository root (the folder above the program's folder); put first on sys.path
  so that `configs` imports from any working directory."""
  root = os.path.dirname(os.path.dirname(os.path.abspath(program_file)))
  if root not in sys.path:
    sys.path.insert(0, root)
  _ROOT[:] = [root]
  return root


def _root() -> str:
  if not _ROOT:
    raise RuntimeError("call cli.repo_root(__file__) before defining config flags")
  return _ROOT[0]


def _resolve_config_path(value: str) -> str:
  path, sep, variant = value.partition(":")
  if not path:
    fail("--config needs a file, e.g. --config=configs/default.py:smoke")
  candidates = [path] if os.path.isabs(path) else [os.path.abspath(path),
                                                     os.path.join(_root(), path)]
  for candidate in candidates:
    if os.path.isfile(candidate):
      return candidate + sep + variant
  fail(f"config file {path} not found (looked in {' and '.join(dict.fromkeys(candidates))})")


def _rewrite_config_argv(name: str) -> str | None:
  """Makes the `--NAME` value in sys.argv an absolute path (see the module docstring);
  returns the file it names, or None when the flag is not given."""
  argv, given = sys.argv, None
  pattern = re.compile(rf"^--?{re.escape(name)}(=(.*))?$")
  for i, arg in enumerate(argv[1:], start=1):
    if arg == "--":
      break
    m = pattern.match(arg)
    if not m:
      continue
    if m.group(1) is not None:
      argv[i] = f"--{name}={_resolve_config_path(m.group(2))}"
      given = argv[i].split("=", 1)[1]
    elif i + 1 < len(argv):
      argv[i + 1] = _resolve_config_path(argv[i + 1])
      given = argv[i + 1]
    else:
      fail(f"flag --{name} needs a value")
  return given


def _unknown_field(error: BaseException, name: str) -> str:
  """'unknown config field ...' with the override that named it and the hint."""
  key = one_line(error).split(";")[0].strip().strip("'\"")
  overrides = [a for a in sys.argv[1:] if re.match(rf"^--?(no)?{re.escape(name)}\.", a)]
  named = [a for a in overrides if re.search(rf"\.{re.escape(key)}(=|$|\.)", a.split("=")[0])]
  hint = one_line(error).split(";", 1)[1].strip() if ";" in one_line(error) else ""
  where = f" in {named[0]}" if named else ""
  return f"unknown config field {key!r}{where}" + (f"; {hint}" if hint else
                                                    "; see the config file for the fields")


def define_config(default: str, name: str = "config",
                  help_string: str = "Config file[:variant,...] (relative to the repository "
                                     "or the working directory).") -> flags.FlagHolder:
  """`config_flags.DEFINE_config_file(name, <repo>/default, lock_config=True)` with the
  path resolution of the module docstring; a bad override is a one-line error here (the
  default config resolves `--NAME.x` overrides as it is defined)."""
  given = _rewrite_config_argv(name)
  default_path = os.path.join(_root(), default)
  _CONFIG_FLAGS[name] = given or default_path
  try:
    return config_flags.DEFINE_config_file(name, default_path, help_string, lock_config=True)
  except (KeyError, AttributeError) as e:
    fail(_unknown_field(e, name))
  except (flags.Error, ValueError, TypeError) as e:
    fail(one_line(e))


def define_workdir(required: bool = True,
                   help_string: str = "Output folder (replaced as a whole by a successful "
                                      "run; see docs/outputs.md).") -> flags.FlagHolder:
  return flags.DEFINE_string("workdir", None, help_string, required=required)


def define_overwrite() -> flags.FlagHolder:
  return flags.DEFINE_bool(
      "overwrite", False, "Use a workdir that is not empty and holds no fd_jax run: its "
      "contents are moved aside to WORKDIR.bak-<time> (a previous run is always replaced).")


def no_extra_args(argv) -> None:
  if len(argv) > 1:
    raise UserError(f"unexpected arguments: {' '.join(argv[1:])} (flags are --name=value)")


def check_workdir(workdir: str) -> None:
  """A UserError now (before any work) when `workdir` cannot be created or written."""
  workdir_lib.check_writable_folder(workdir, "workdir")


def check_output_file(path: str, what: str = "output") -> None:
  """A UserError now when the file `path` cannot be written (its folder is created)."""
  workdir_lib.check_writable_folder(path, what, is_file=True)


def prepare_workdir(workdir: str, overwrite: bool) -> None:
  """The workdir checks of a program: writable, and with `overwrite` a non-empty folder
  that holds no fd_jax run is moved aside now (the run replaces it otherwise refuses)."""
  check_workdir(workdir)
  if overwrite:
    moved = workdir_lib.move_aside(workdir)
    if moved:
      print(f"note: moved the previous contents of {workdir} to {moved}", file=sys.stderr)


def _parse_flags(argv):
  try:
    args = flags.FLAGS(argv)
  except (KeyError, AttributeError) as e:
    fail(_unknown_field(e, next(iter(_CONFIG_FLAGS), "config")))
  except (flags.Error, ValueError, TypeError) as e:
    fail(one_line(e))
  for name, path in _CONFIG_FLAGS.items():
    value = flags.FLAGS[name].value
    if type(value).__name__ == "_ErrorConfig":  # the loader keeps an IOError for later
      try:
        value.lock()
      except OSError as e:
        fail(f"cannot load config {path}: {one_line(e.__cause__ or e)}")
  return args


def _guarded(main):
  def wrapped(argv):
    logging.getLogger("jax").setLevel(logging.WARNING)
    try:
      main(argv)
    except UserError as e:
      fail(str(e))
    except app.UsageError as e:
      fail(str(e))
    except KeyboardInterrupt:
      fail("interrupted", 130)
    except OSError as e:
      if e.filename is None:
        raise
      fail(f"{e.strerror or e}: {e.filename}")
  return wrapped


def run(main) -> None:
  """`absl.app.run(main)` with one-line errors (module docstring), after
  `fd_jax.allocator.reuse_freed_memory()`."""
  allocator.reuse_freed_memory()
  app.run(_guarded(main), flags_parser=_parse_flags)
