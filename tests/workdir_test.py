"""Tests for fd_jax.data.workdir.StagedWorkdir: replace as a whole, the lock, signals, stale
stages."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from fd_jax.data import workdir as workdir_lib
from fd_jax.data import writers
from fd_jax.errors import UserError


def _listing(folder):
  return sorted(os.listdir(folder))


def _commit_run(workdir, files):
  stage = workdir_lib.StagedWorkdir(str(workdir))
  for name, text in files.items():
    with writers.atomic_write(stage.file(*name.split("/")), "w") as f:
      f.write(text)
  stage.commit()


# --- replace as a whole ---------------------------------------------------------------


def test_commit_replaces_a_previous_run_as_a_whole(tmp_path):
  workdir = tmp_path / "run"
  _commit_run(workdir, {"views/+30.png": "old", "metrics.json": "{}", "log.txt": "old"})
  assert _listing(workdir) == [workdir_lib.RUN_MARKER, "log.txt", "metrics.json", "views"]
  stage = workdir_lib.StagedWorkdir(str(workdir))
  assert os.path.isdir(stage.path) and os.path.dirname(stage.path) == str(tmp_path)
  writers.save_json(stage.file("metrics.json"), {"psnr": 20.0})
  writers.save_png(stage.file("views", "+10.png"), np.zeros((2, 2, 3)))
  assert (workdir / "views" / "+30.png").read_text() == "old"  # untouched until commit
  stage.commit()
  assert _listing(workdir) == [workdir_lib.RUN_MARKER, "metrics.json", "views"]
  assert _listing(workdir / "views") == ["+10.png"]  # the old +30 view is gone
  assert json.loads((workdir / "metrics.json").read_text()) == {"psnr": 20.0}
  marker = json.loads((workdir / workdir_lib.RUN_MARKER).read_text())
  assert marker["pid"] == os.getpid() and marker["format"] == 1
  assert _listing(tmp_path) == ["run"]  # no staging, old copy or lock file left


def test_a_copied_run_is_replaced(tmp_path):
  import shutil  # pylint: disable=g-import-not-at-top
  _commit_run(tmp_path / "demo", {"views/+30.png": "x", "views/+00.png": "y"})
  shutil.copytree(tmp_path / "demo", tmp_path / "x")
  _commit_run(tmp_path / "x", {"views/+00.png": "new"})
  assert _listing(tmp_path / "x" / "views") == ["+00.png"]
  assert (tmp_path / "x" / "views" / "+00.png").read_text() == "new"


def test_commit_creates_a_new_workdir_and_its_parents(tmp_path):
  workdir = tmp_path / "a" / "b" / "run"
  _commit_run(workdir, {"m.json": "[1, 2]"})
  assert _listing(workdir) == [workdir_lib.RUN_MARKER, "m.json"]
  assert _listing(workdir.parent) == ["run"]


def test_an_empty_existing_folder_is_used(tmp_path):
  (tmp_path / "run").mkdir()
  _commit_run(tmp_path / "run", {"a.txt": "a"})
  assert _listing(tmp_path / "run") == [workdir_lib.RUN_MARKER, "a.txt"]


def test_a_foreign_non_empty_folder_is_refused(tmp_path):
  workdir = tmp_path / "mine"
  workdir.mkdir()
  (workdir / "thesis.tex").write_text("precious")
  with pytest.raises(UserError, match="is not empty and holds no fd_jax run.*--overwrite"):
    workdir_lib.StagedWorkdir(str(workdir))
  assert _listing(tmp_path) == ["mine"] and _listing(workdir) == ["thesis.tex"]


def test_overwrite_moves_a_foreign_folder_aside(tmp_path, capsys):
  workdir = tmp_path / "mine"
  workdir.mkdir()
  (workdir / "thesis.tex").write_text("precious")
  stage = workdir_lib.StagedWorkdir(str(workdir), overwrite=True)
  writers.save_json(stage.file("m.json"), {})
  stage.commit()
  assert _listing(workdir) == [workdir_lib.RUN_MARKER, "m.json"]
  aside = stage.moved_aside
  assert os.path.basename(aside).startswith("mine.bak-")
  assert (tmp_path / os.path.basename(aside) / "thesis.tex").read_text() == "precious"
  assert aside in capsys.readouterr().err


def test_move_aside(tmp_path):
  assert workdir_lib.move_aside(str(tmp_path / "missing")) is None
  _commit_run(tmp_path / "run", {"a": "a"})
  # A previous run stays (replaced later).
  assert workdir_lib.move_aside(str(tmp_path / "run")) is None
  (tmp_path / "mine").mkdir()
  (tmp_path / "mine" / "x").write_text("x")
  moved = workdir_lib.move_aside(str(tmp_path / "mine"))
  assert not (tmp_path / "mine").exists() and open(os.path.join(moved, "x")).read() == "x"
  assert sorted(_listing(tmp_path)) == sorted(["run", os.path.basename(moved)])


def test_discard_leaves_nothing_and_keeps_the_old_run(tmp_path):
  stage = workdir_lib.StagedWorkdir(str(tmp_path / "run"))
  writers.save_json(stage.file("sub", "m.json"), {})
  stage.discard()
  stage.discard()  # twice is fine
  assert _listing(tmp_path) == []
  _commit_run(tmp_path / "kept", {"a.txt": "a"})
  stage = workdir_lib.StagedWorkdir(str(tmp_path / "kept"))
  writers.save_json(stage.file("a.txt"), "replaced?")
  stage.discard()
  assert _listing(tmp_path) == ["kept"]
  assert (tmp_path / "kept" / "a.txt").read_text() == "a"
  with pytest.raises(RuntimeError, match="already"):
    stage.commit()


def test_context_manager_commits_or_discards(tmp_path):
  with workdir_lib.StagedWorkdir(str(tmp_path / "ok")) as stage:
    writers.save_json(stage.file("m.json"), 1)
  assert _listing(tmp_path / "ok") == [workdir_lib.RUN_MARKER, "m.json"]
  with pytest.raises(KeyboardInterrupt):
    with workdir_lib.StagedWorkdir(str(tmp_path / "ok")) as stage:
      writers.save_json(stage.file("other.json"), 2)
      raise KeyboardInterrupt
  assert _listing(tmp_path / "ok") == [workdir_lib.RUN_MARKER, "m.json"]
  assert _listing(tmp_path) == ["ok"]


# --- exclusive ------------------------------------------------------------------------


def test_a_second_stage_on_the_same_workdir_fails_at_once_naming_the_pid(tmp_path):
  first = workdir_lib.StagedWorkdir(str(tmp_path / "run"))
  t = time.perf_counter()
  with pytest.raises(UserError, match=rf"in use by another run \(pid {os.getpid()}\)"):
    workdir_lib.StagedWorkdir(str(tmp_path / "run"))
  assert time.perf_counter() - t < 1.0
  other = workdir_lib.StagedWorkdir(str(tmp_path / "other"))  # another workdir is independent
  other.discard()
  first.commit()
  workdir_lib.StagedWorkdir(str(tmp_path / "run")).discard()  # free again after the commit
  assert _listing(tmp_path) == ["run"]


# SIGINT is restored first: a shell starts background jobs with SIGINT ignored, and a
# child of such a job (a `make test &`) would inherit that and never see the signal.
_HOLDER = textwrap.dedent("""
    import signal, sys, time
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from fd_jax.data import workdir as workdir_lib
    stage = workdir_lib.StagedWorkdir(sys.argv[1])
    with open(stage.file("views", "+10.png"), "w") as f:
      f.write("partial")
    print("ready", flush=True)
    time.sleep(60)
    stage.commit()
""")


def _start_holder(workdir):
  proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(workdir)], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
  assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
  return proc


def test_concurrent_start_in_another_process_is_refused(tmp_path):
  holder = _start_holder(tmp_path / "run")
  try:
    with pytest.raises(UserError, match=rf"in use by another run \(pid {holder.pid}\)"):
      workdir_lib.StagedWorkdir(str(tmp_path / "run"))
  finally:
    holder.kill()
    holder.wait()
  # The kernel dropped the dead holder's lock; its staging folder is stale and removed.
  stale = [p for p in os.listdir(tmp_path) if ".partial-" in p]
  assert len(stale) == 1
  stage = workdir_lib.StagedWorkdir(str(tmp_path / "run"))
  assert not os.path.exists(tmp_path / stale[0])
  stage.commit()
  assert _listing(tmp_path) == ["run"]


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 128 + signal.SIGTERM),
                                       (signal.SIGINT, -signal.SIGINT)])
def test_signal_during_the_run_removes_the_staging_folder(tmp_path, sig, code):
  _commit_run(tmp_path / "run", {"metrics.json": "old"})
  holder = _start_holder(tmp_path / "run")
  assert [p for p in os.listdir(tmp_path) if ".partial-" in p]
  holder.send_signal(sig)
  assert holder.wait(timeout=30) == code, holder.stderr.read()
  assert _listing(tmp_path) == ["run"]  # staging and lock file gone
  assert (tmp_path / "run" / "metrics.json").read_text() == "old"


def test_stale_staging_of_a_killed_run_is_removed(tmp_path):
  workdir = tmp_path / "run"
  _commit_run(workdir, {"a": "a"})
  for stale in (".run.partial-999999-abc", ".run.old-999999-def"):
    os.makedirs(tmp_path / stale / "views")
  os.makedirs(tmp_path / ".other.partial-1-x")  # another workdir's: not ours to remove
  stage = workdir_lib.StagedWorkdir(str(workdir))
  assert sorted(p for p in _listing(tmp_path) if "partial" in p or "old" in p) == sorted(
      [".other.partial-1-x", os.path.basename(stage.path)])
  stage.commit()
  assert _listing(tmp_path) == [".other.partial-1-x", "run"]


# --- errors ---------------------------------------------------------------------------


def test_workdir_errors(tmp_path):
  (tmp_path / "file").write_text("x")
  with pytest.raises(UserError, match="not a folder"):
    workdir_lib.StagedWorkdir(str(tmp_path / "file"))
  with pytest.raises(UserError, match="cannot create the workdir's parent"):
    workdir_lib.StagedWorkdir(str(tmp_path / "file" / "sub" / "run"))
  with pytest.raises(UserError, match="not a root"):
    workdir_lib.StagedWorkdir("/")
  assert _listing(tmp_path) == ["file"]


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_workdir_in_proc_is_a_user_error():
  with pytest.raises(UserError, match="/proc/x"):
    workdir_lib.StagedWorkdir("/proc/x")
  with pytest.raises(UserError, match="/proc/x"):
    workdir_lib.check_writable_folder("/proc/x/y")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can write into read-only folders")
def test_unwritable_parent(tmp_path):
  parent = tmp_path / "ro"
  parent.mkdir()
  parent.chmod(0o555)
  try:
    with pytest.raises(UserError, match="not writable"):
      workdir_lib.StagedWorkdir(str(parent / "run"))
    assert _listing(parent) == []
  finally:
    parent.chmod(0o755)
