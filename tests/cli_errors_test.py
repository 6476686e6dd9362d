"""Every program answers a user's slip with one line on stderr and exit 2, no traceback.

The slips fail before any work, so each case costs one interpreter start (mostly the JAX
import); the cases of a program run two at a time. Programs run from a folder outside
the repository to check that configs are found relative to the program file.
"""

import concurrent.futures
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _program(name):
  folder = "benchmarks" if name.endswith("_bench") else "experiments"
  return os.path.join(ROOT, folder, f"{name}.py")


def _run(name, args, cwd):
  proc = subprocess.run([sys.executable, _program(name), *args], capture_output=True,
                        text=True, cwd=cwd, timeout=300)
  return proc.returncode, proc.stderr


def _check_all(name, cases, cwd):
  with concurrent.futures.ThreadPoolExecutor(2) as pool:
    results = list(pool.map(lambda c: _run(name, c[0], cwd), cases))
  for (args, want), (code, err) in zip(cases, results):
    lines = err.strip().splitlines()
    assert code == 2, (args, code, err[-2000:])
    assert "Traceback" not in err, (args, err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, err)
    assert want in lines[0], (args, lines[0])


def test_each_program_slips_fast(tmp_path):
  """The main slips, one start each (about ten interpreter starts)."""
  w = f"--workdir={tmp_path / 'out'}"
  _check_all("complete_scene", [
      ([w, "--config.optimise.iter=5"],
       "unknown config field 'iter' in --config.optimise.iter=5; Did you mean \"iters\""),
      ([w, "--config=configs/default.py:smoke", "--config.optimise.iters=abc"],
       "flag --config.optimise.iters=abc: invalid literal for int()"),
      (["--workdir=/proc/x"], "/proc"),
  ], cwd=str(tmp_path))
  _check_all("evaluate", [
      ([w, "--config.eval.angle=(10,)"], "Did you mean \"angles\""),
      (["--workdir=/proc/x/eval"], "/proc"),
  ], cwd=str(tmp_path))
  _check_all("merge_results", [([w], "is not a folder")], cwd=str(tmp_path))
  _check_all("convert_flash3d", [
      ([f"--checkpoint={tmp_path / 'nope.pth'}", "--output=/proc/x/a.npz"], "/proc"),
  ], cwd=str(tmp_path))
  _check_all("motorcycle_stereo", [(["--config.foo=1"], "unknown config field 'foo'")],
             cwd=str(tmp_path))
  _check_all("flash3d_bench", [(["--width=7"], "--width=7 must be at least 32")],
             cwd=str(tmp_path))
  assert os.listdir(tmp_path) == []


@pytest.mark.slow
def test_complete_scene_slips(tmp_path):
  w = f"--workdir={tmp_path / 'out'}"
  _check_all("complete_scene", [
      ([w, "--config.optimise.iter=5"],
       "unknown config field 'iter' in --config.optimise.iter=5; Did you mean \"iters\""),
      ([w, "--config=configs/default.py:smoke", "--config.foo=1"],
       "unknown config field 'foo' in --config.foo=1"),
      ([w, "--config=configs/default.py:smoke", "--config.optimise.iters=abc"],
       "flag --config.optimise.iters=abc: invalid literal for int()"),
      ([w, "--config.input.fx=wide"], "could not convert string to float: 'wide'"),
      ([w, "--config=configs/default.py:nope"], "unknown config variant 'nope'"),
      ([w, "--config=configs/nothere.py"], "config file configs/nothere.py not found"),
      (["--workdir=/proc/x"], "/proc"),
      ([w, "--config.input.width=7"],
       "input.width=7: the working size must be 0 (the image's own) or at least 32 px"),
      ([w, "stray"], "unexpected arguments: stray"),
      (["--config=configs/default.py:smoke"], "--workdir"),
      ([w, "--no_such_flag=1"], "no_such_flag"),
  ], cwd=str(tmp_path))
  assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_evaluate_and_merge_slips(tmp_path):
  w = f"--workdir={tmp_path / 'eval'}"
  _check_all("evaluate", [
      ([w, "--config.eval.angle=(10,)"], "Did you mean \"angles\""),
      ([w, "--config=configs/eval_replica20.py:smoke", "--config.eval.num_shards=two"],
       "--config.eval.num_shards=two"),
      (["--workdir=/proc/x/eval"], "/proc"),
      ([w, "--config=configs/eval_replica20.py:smoke"], "set --config.data.root=DIR"),
  ], cwd=str(tmp_path))
  _check_all("merge_results", [
      ([w, "--config.pipeline.optimise.iter=5"], "Did you mean \"iters\""),
      ([w], "is not a folder"),
  ], cwd=str(tmp_path))
  assert not (tmp_path / "eval").exists()


@pytest.mark.slow
def test_convert_motorcycle_and_bench_slips(tmp_path):
  _check_all("convert_flash3d", [
      ([f"--output={tmp_path / 'a.npz'}"], "--checkpoint"),
      ([f"--checkpoint={tmp_path / 'nope.pth'}", "--output=/proc/x/a.npz"], "/proc"),
      ([f"--checkpoint={tmp_path / 'nope.pth'}", f"--output={tmp_path / 'a.bin'}"],
       "must end in .npz"),
      ([f"--checkpoint={tmp_path / 'nope.pth'}", f"--output={tmp_path / 'a.npz'}"],
       "not found"),
  ], cwd=str(tmp_path))
  _check_all("motorcycle_stereo", [
      (["--scale=big"], "--scale"),
      (["--scale=100"], "--scale=100.0 must be between"),
      (["--config.foo=1"], "unknown config field 'foo'"),
      (["--workdir=/proc/x"], "/proc"),
  ], cwd=str(tmp_path))
  _check_all("flash3d_bench", [
      (["--width=7"], "--width=7 must be at least 32"),
      (["--repeats=x"], "invalid int value"),
      (["--bogus"], "unrecognized arguments: --bogus"),
  ], cwd=str(tmp_path))
  _check_all("seen_region_bench", [
      (["--size=big"], "--size is WxH"),
      (["--size=16x16"], "both sides >= 32 px"),
      (["--angles=0,10"], "yaw 0 is always the last column"),
      (["--moves=forward"], "--moves comma-separated MOVE:METRES"),
      (["--moves=sideways:0.3"], "unknown move 'sideways'"),
  ], cwd=str(tmp_path))
  assert os.listdir(tmp_path) == []
