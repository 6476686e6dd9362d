"""The Ray executor on a real two-node cluster: run by tests/executor_test.py inside a
network namespace with only loopback and a pid namespace of its own (FD_JAX_RAY_NETNS=1;
not collected by the suite itself: the file name is not *_test.py).

The cluster (`ray start --head` + one worker node, one CPU each, dashboard and usage
statistics off) lives for this module and is stopped after it. Checked: every node is at
127.0.0.1; the synthetic smoke evaluation through Ray writes the records, table.json,
table.md and report.html of the serial run; a worker killed in the middle of a run is
replaced and the run completes with every record (both in one run, to keep the cost
down); complete_folder.py completes three photographs through the cluster as the serial
pipeline does; an error inside a task comes back as itself.
"""

import dataclasses
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest

if os.environ.get("FD_JAX_RAY_NETNS") != "1":
  pytest.skip("run by tests/executor_test.py inside a network namespace of its own",
              allow_module_level=True)

# pylint: disable=g-import-not-at-top,wrong-import-position
import batch_test
from configs import eval_synthetic
from fd_jax import executor
from fd_jax.completion import batch, pipeline
from fd_jax.data import workdir as workdir_lib
from fd_jax.errors import UserError
from fd_jax.evaluation import runner
# pylint: enable=g-import-not-at-top,wrong-import-position

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RAY = os.path.join(os.path.dirname(sys.executable), "ray")
ADDRESS = "127.0.0.1:6379"
# The synthetic smoke evaluation (3 methods) on 2 rooms at its smallest sizes.
SMALL = {"data.synthetic_count": 2, "data.synthetic_width": 120, "data.synthetic_height": 68,
         "data.synthetic_supersample": 1, "pipeline.input.width": 64,
         "pipeline.input.height": 36, "eval.angles": (-10.0, 20.0),
         "pipeline.schedule.angles": (20.0, -10.0), "metrics.fid_extractor": ""}
RAY_FLAGS = ["--config.eval.executor=ray", f"--config.eval.ray_address={ADDRESS}"]


def _flags(overrides):
  return [f"--config.{k}={v!r}" if isinstance(v, tuple) else f"--config.{k}={v}"
          for k, v in overrides.items()]


@pytest.fixture(scope="module")
def cluster():
  temp = tempfile.mkdtemp(prefix="fdray-")  # short: Ray's socket paths must fit 107 bytes
  common = ["--num-cpus=1", "--num-gpus=0", f"--temp-dir={temp}",
            "--object-store-memory=100000000", "--disable-usage-stats"]
  start = time.perf_counter()
  subprocess.run([RAY, "start", "--head", "--node-ip-address=127.0.0.1", "--port=6379",
                  "--include-dashboard=false", *common], check=True, capture_output=True)
  subprocess.run([RAY, "start", f"--address={ADDRESS}", *common], check=True,
                 capture_output=True)
  print(f"\nray cluster started in {time.perf_counter() - start:.1f}s")
  try:
    yield ADDRESS
  finally:
    print(f"\nCPU seconds of this namespace's processes: {_namespace_cpu_s()}")
    subprocess.run([RAY, "stop", "--force"], capture_output=True, check=False)
    shutil.rmtree(temp, ignore_errors=True)


def _namespace_cpu_s() -> str:
  """CPU seconds of every process of this pid namespace (its own /proc) that is alive or
  was waited for, plus this process's (the test's whole cost, near enough), and the
  largest shares by process title."""
  tick, share = os.sysconf("SC_CLK_TCK"), {}
  for pid in filter(str.isdigit, os.listdir("/proc")):
    if int(pid) == os.getpid():
      continue
    try:
      stat = open(f"/proc/{pid}/stat", encoding="utf-8").read()
      with open(f"/proc/{pid}/cmdline", "rb") as f:
        title = os.path.basename(f.read().split(b"\0")[0].decode(errors="replace"))[:40]
    except OSError:
      continue
    seconds = sum(int(f) for f in stat.rsplit(")", 1)[1].split()[11:15]) / tick
    share[title] = share.get(title, 0.0) + seconds  # utime stime cutime cstime
  me = resource.getrusage(resource.RUSAGE_SELF)
  kids = resource.getrusage(resource.RUSAGE_CHILDREN)
  share["pytest + its programs"] = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
  top = sorted(share.items(), key=lambda kv: -kv[1])[:8]
  return f"{sum(share.values()):.1f} (" + ", ".join(f"{k} {v:.1f}" for k, v in top) + ")"


def _program(name, *args):
  return [sys.executable, os.path.join(ROOT, "experiments", name), *args]


def _evaluate(workdir, root, *extra):
  return _program("evaluate.py", "--config=configs/eval_synthetic.py:smoke",
                  f"--workdir={workdir}", f"--config.data.root={root}", *_flags(SMALL), *extra)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
  """The smoke evaluation with the local executor, in this process (writes the suite).
  Returns (base, its workdir): the other runs' workdirs go into base too, so that every
  report links the suite by the same relative path."""
  base = tmp_path_factory.mktemp("runs")
  config = eval_synthetic.get_config("smoke")
  config.update_from_flattened_dict({**SMALL, "data.root": str(base / "suite")})
  config.lock()
  runner.run(config, str(base / "serial"))
  return base, base / "serial"


def test_every_node_of_the_cluster_is_at_loopback(cluster):
  import ray  # pylint: disable=g-import-not-at-top
  links = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True, check=True)
  assert [line.split()[1] for line in links.stdout.splitlines()] == ["lo", "lo"], links.stdout
  ray.init(address=cluster, logging_level="WARNING")
  try:
    nodes = [n for n in ray.nodes() if n["Alive"]]
    assert len(nodes) == 2
    assert {n["NodeManagerAddress"] for n in nodes} == {"127.0.0.1"}
    assert ray.cluster_resources()["CPU"] == 2
  finally:
    ray.shutdown()


def test_a_task_user_error_comes_back_as_itself_and_unfit_requests_are_refused(
    cluster, tmp_path):
  """A UserError raised inside a task (a photograph too small for the pipeline) is raised
  by run_units as that UserError; a task asking for a GPU the cluster lacks is refused
  before anything is submitted."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  Image.new("RGB", (20, 20)).save(tmp_path / "tiny.png")
  unit = batch.PhotoUnit(batch_test.tiny_config().pipeline, str(tmp_path / "tiny.png"),
                         str(tmp_path / "out"))
  on_ray = executor.ExecutorSettings("ray", cluster, 1.0, 0.0, 1, "batch")
  with pytest.raises(UserError, match="is 20x20; images must be at least 32 px a side"):
    executor.run_units(batch.complete_photo, [unit], on_ray, log=lambda line: None)
  gpu = dataclasses.replace(on_ray, ray_gpus_per_task=1.0)
  with pytest.raises(UserError, match="a task asks for 1 CPU and 1 GPU but the Ray cluster "
                                      "has 2 CPU and 0 GPU; lower batch.ray_cpus_per_task"):
    executor.run_units(batch.complete_photo, [unit], gpu, log=lambda line: None)
  assert not (tmp_path / "out").exists()


def _same_outputs(a, b):
  """`b` holds the serial run `a`'s records (timings aside), table.json, table.md and
  report.html, and the same result images."""
  files = lambda w, sub: sorted(os.path.relpath(os.path.join(d, f), w)
                                for d, _, fs in os.walk(w / sub) for f in fs)
  assert files(b, "records") == files(a, "records") and len(files(a, "records")) == 6
  for rel in files(a, "records"):
    ra, rb = (json.loads((w / rel).read_text()) for w in (a, b))
    for r in (ra, rb):
      r.pop("timing_s"), r.pop("pipeline_timing_s", None)
    assert ra == rb, rel
  for name in ("table.json", "table.md", "report.html"):
    assert (b / name).read_bytes() == (a / name).read_bytes(), name
  assert files(b, "results") == files(a, "results")
  for rel in files(a, "results"):
    assert (b / rel).read_bytes() == (a / rel).read_bytes(), rel


def _task_workers(function: str) -> list[int]:
  """Pids of Ray workers running `function` now (their process title is ray::NAME)."""
  out = []
  for pid in filter(str.isdigit, os.listdir("/proc")):
    try:
      with open(f"/proc/{pid}/cmdline", "rb") as f:
        title = f.read().split(b"\0")[0]
    except OSError:
      continue
    if title == f"ray::{function}".encode():
      out.append(int(pid))
  return out


def test_evaluation_on_ray_survives_a_killed_worker_and_writes_the_serial_outputs(
    cluster, serial):
  """One run through the cluster (one run, to keep the module's cost down): the first
  worker seen running a unit is killed (SIGKILL) at once; Ray runs that unit again and
  the evaluation completes with every record, and with the serial run's records, table
  and report."""
  base, expected = serial
  w = base / "ray"
  cmd = _evaluate(w, base / "suite", *RAY_FLAGS)
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=ROOT)
  killed, deadline = None, time.monotonic() + 300
  while killed is None and proc.poll() is None and time.monotonic() < deadline:
    workers = _task_workers("evaluate_unit")
    if workers:
      killed = workers[0]
      os.kill(killed, signal.SIGKILL)
    time.sleep(0.02)
  out, _ = proc.communicate(timeout=600)
  assert killed is not None, "no worker ran evaluate_unit before the run ended:\n" + out
  assert proc.returncode == 0, out[-4000:]
  assert "ray: 2 node(s) at 127.0.0.1, 127.0.0.1; 2 CPU, 0 GPU" in out, out[-4000:]
  assert "submitting 6 unit(s) to Ray" in out
  assert "scene 101 done" in out and "scene 100 done" in out
  _same_outputs(expected, w)


def test_complete_folder_on_ray_completes_three_photographs(cluster, tmp_path):
  photos = batch_test.write_photos(tmp_path / "in", ["a.jpg", "b.png", "c.jpg"])
  out = tmp_path / "out"
  flags = _flags(batch_test.TINY) + ["--config.batch.executor=ray",
                                     f"--config.batch.ray_address={cluster}"]
  cmd = _program("complete_folder.py", "--config=configs/complete_folder.py:smoke",
                 f"--input_dir={photos}", f"--output_dir={out}", *flags)
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600,
                        check=False)
  assert proc.returncode == 0, proc.stderr[-4000:]
  summary = json.loads((out / "batch.json").read_text())
  assert {k: v["status"] for k, v in summary["photos"].items()} == {
      "a.jpg": "done", "b.png": "done", "c.jpg": "done"}
  for stem in "abc":
    assert (out / stem / workdir_lib.RUN_MARKER).is_file()
  # What a worker made is what the pipeline makes here from the same photograph.
  config = batch_test.tiny_config()
  cfg = config.pipeline.copy_and_resolve_references()
  with cfg.unlocked():
    cfg.input.image = str(photos / "b.png")
  pipeline.run(cfg, str(tmp_path / "single"))
  # scene.ply holds the scene in full (float32; the default run writes no scene.npz).
  assert (out / "b" / "scene.ply").read_bytes() == (tmp_path / "single" / "scene.ply").read_bytes()
