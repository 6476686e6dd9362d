"""fd_jax.executor: the local executor, its settings and the missing extra; and both
programs (evaluate.py, complete_folder.py) on a real Ray cluster of two nodes, started
inside a network namespace of its own (tests/ray_cluster_checks.py)."""

import importlib.util
import os
import re
import secrets
import shutil
import subprocess
import sys

import ml_collections
import pytest

from configs import default
from fd_jax import executor
from fd_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHECKS = os.path.join(ROOT, "tests", "ray_cluster_checks.py")


def _settings(kind="local", section="eval", **fields):
  c = ml_collections.ConfigDict()
  default.add_executor_fields(c)
  c.executor = kind
  c.update(fields)
  return executor.settings_from_config(c, section)


def _square(x):
  return x * x


def test_local_executor_runs_units_in_order_and_reports_each():
  seen = []
  got = executor.run_units(_square, [3, 1, 2], _settings(),
                           on_result=lambda unit, result: seen.append((unit, result)))
  assert got == [9, 1, 4] and seen == [(3, 9), (1, 1), (2, 4)]


def test_defaults_are_local_one_cpu_no_gpu_three_retries():
  s = _settings()
  assert (s.executor, s.ray_address, s.ray_cpus_per_task, s.ray_gpus_per_task,
          s.ray_max_retries) == ("local", "", 1.0, 0.0, 3)


@pytest.mark.parametrize("fields,message", [
    ({"executor": "dask"}, "unknown eval.executor 'dask'; use local or ray"),
    ({"ray_cpus_per_task": -1.0}, "eval.ray_cpus_per_task=-1.0 must be >= 0"),
    ({"ray_gpus_per_task": -0.5}, "eval.ray_gpus_per_task=-0.5 must be >= 0"),
    ({"ray_max_retries": -2}, "eval.ray_max_retries=-2 must be >= 0"),
])
def test_bad_settings_are_user_errors(fields, message):
  with pytest.raises(UserError) as info:
    _settings(**fields)
  assert str(info.value) == message


def test_ray_without_the_extra_names_it_and_turns_usage_stats_off(monkeypatch):
  monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
  monkeypatch.delenv("RAY_USAGE_STATS_ENABLED", raising=False)
  with pytest.raises(UserError) as info:
    executor.run_units(_square, [1], _settings("ray", "batch"))
  assert str(info.value) == ("batch.executor=ray needs Ray, the [ray] extra: pip install -e "
                             "'.[ray]'; or use --config.batch.executor=local")
  assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
  monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "1")  # the user's choice is kept
  with pytest.raises(UserError):
    executor.run_units(_square, [1], _settings("ray"))
  assert os.environ["RAY_USAGE_STATS_ENABLED"] == "1"
  assert executor.run_units(_square, [], _settings("ray")) == []  # nothing to do: no Ray


def _namespace_problem() -> str | None:
  """Why a network + pid namespace with loopback up cannot be made here, or None."""
  if shutil.which("unshare") is None or shutil.which("ip") is None:
    return "needs unshare and ip (util-linux, iproute2)"
  proc = subprocess.run(["unshare", "--net", "--pid", "--fork", "--mount-proc", "ip", "link",
                         "set", "lo", "up"], capture_output=True, text=True, check=False)
  if proc.returncode:
    return f"unshare --net --pid is not permitted here ({proc.stderr.strip()[:200]})"
  return None


@pytest.mark.slow
def test_programs_on_a_ray_cluster_in_a_network_namespace_of_its_own():
  """tests/ray_cluster_checks.py in a fresh network namespace (only loopback, so every
  Ray process binds 127.0.0.1 and nothing leaves the machine) and pid namespace (its own
  /proc: `ray stop` and the worker it kills see only this cluster's processes; all of
  them end with it). Ray's usage statistics are off; the cluster's token is made here."""
  if importlib.util.find_spec("ray") is None:
    pytest.skip("needs the [ray] extra (pip install -e '.[ray]'; CI installs it)")
  problem = _namespace_problem()
  if problem:
    pytest.skip(problem)
  # The cluster's processes inherit this session's JAX compilation cache (tests/conftest.py):
  # the serial run, the drivers and the workers compile each shape once between them.
  env = {**os.environ, "FD_JAX_RAY_NETNS": "1", "FD_JAX_NATIVE_THREADS": "1",
         "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32),
         "PYTHONPATH": os.pathsep.join([ROOT, *filter(None, [os.environ.get("PYTHONPATH")])])}
  env.pop("PYTEST_XDIST_WORKER", None)
  env.pop("FD_JAX_TEST_OWNS_JAX_CACHE", None)  # the cache is this session's to remove
  cmd = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "sh", "-c",
         'ip link set lo up && exec "$0" -m pytest -q -x -rs --durations=6 -p no:cacheprovider -s "$1"',
         sys.executable, CHECKS]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=900,
                        check=False)
  out = proc.stdout + proc.stderr
  assert proc.returncode == 0, out[-6000:]
  summary = [line for line in proc.stdout.splitlines() if re.match(r"^\d+ passed", line)]
  assert summary and re.match(r"^4 passed in ", summary[-1]), out[-3000:]
  assert "skipped" not in summary[-1] and "failed" not in summary[-1], summary[-1]
  print(proc.stdout[-1500:])  # the cluster's start time and CPU seconds (pytest -s)
