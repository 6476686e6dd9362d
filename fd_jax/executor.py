"""Runs independent units of work serially or as Ray tasks (the optional `[ray]` extra).

A unit is one (method, scene) of an evaluation (`fd_jax.evaluation.runner`) or one
photograph of a batch (`fd_jax.completion.batch`). Both executors call the same function:

  settings = executor.settings_from_config(config.eval, "eval")  # eval.executor, eval.ray_*
  executor.run_units(fn, units, settings, on_result=..., log=log)

`fn(unit) -> result` must be a module-level function (Ray pickles it by reference; every
node imports the same fd_jax) and safe to run twice: the callers write their outputs
atomically and skip finished units, so a retried task only redoes unfinished work.

  local  fn(unit) for each unit in order, in this process (no Ray needed).
  ray    one Ray task per unit declaring `ray_cpus_per_task` CPUs and `ray_gpus_per_task`
         GPUs (fractions allowed; Ray sets CUDA_VISIBLE_DEVICES for a task's GPUs); a task
         whose worker process died is run again up to `ray_max_retries` times (an
         exception raised by `fn` is not retried: it is re-raised here, a UserError as
         itself). `ray_address`: "" starts a local cluster for this run (dashboard off),
         "auto" joins the cluster of this machine (`ray start`), HOST:PORT joins that
         cluster's head. Ray's usage statistics are off unless the user set
         RAY_USAGE_STATS_ENABLED. Results arrive in completion order. A request that
         the cluster's nodes cannot meet at the start (more CPUs or GPUs per task than
         it has) is a UserError before anything is submitted.

`on_result(unit, result)` is called in this process for every finished unit (the order
of `units` for local, completion order for ray); `run_units` returns the results in the
order of `units`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Sequence

from fd_jax.errors import UserError

__all__ = ["EXECUTORS", "ExecutorSettings", "settings_from_config", "run_units",
           "RAY_EXTRA"]

EXECUTORS = ("local", "ray")
RAY_EXTRA = "pip install -e '.[ray]'"


@dataclasses.dataclass(frozen=True)
class ExecutorSettings:
  """Plain values of a config section's `executor` and `ray_*` fields; `section` names
  the config section in messages (e.g. "eval")."""

  executor: str
  ray_address: str
  ray_cpus_per_task: float
  ray_gpus_per_task: float
  ray_max_retries: int
  section: str = "eval"


def settings_from_config(section_cfg, section: str) -> ExecutorSettings:
  """Checked `ExecutorSettings` of a config section (configs/default.py
  `add_executor_fields`); bad values are UserErrors naming the field."""
  s = ExecutorSettings(str(section_cfg.executor), str(section_cfg.ray_address).strip(),
                       float(section_cfg.ray_cpus_per_task),
                       float(section_cfg.ray_gpus_per_task), int(section_cfg.ray_max_retries),
                       section)
  if s.executor not in EXECUTORS:
    raise UserError(f"unknown {section}.executor {s.executor!r}; use local or ray")
  for name in ("ray_cpus_per_task", "ray_gpus_per_task", "ray_max_retries"):
    if getattr(s, name) < 0:
      raise UserError(f"{section}.{name}={getattr(s, name)} must be >= 0")
  return s


def run_units(fn: Callable[[Any], Any], units: Sequence, settings: ExecutorSettings, *,
              on_result: Callable[[Any, Any], None] | None = None,
              log: Callable[[str], None] = print,
              label: Callable[[Any], str] = str) -> list:
  """Runs `fn` on every unit with `settings.executor` (module docstring); `label(unit)`
  names a unit in messages."""
  units = list(units)
  on_result = on_result or (lambda unit, result: None)
  if settings.executor == "local" or not units:
    results = []
    for unit in units:
      results.append(fn(unit))
      on_result(unit, results[-1])
    return results
  ray = _import_ray(settings)
  _connect(ray, settings, log)
  try:
    return _run_on_ray(ray, fn, units, settings, on_result, label)
  finally:
    ray.shutdown()


def _import_ray(settings: ExecutorSettings):
  # Ray reads the variable at import (its default would ask to report usage).
  os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
  try:
    import ray  # pylint: disable=g-import-not-at-top
  except ImportError:
    raise UserError(f"{settings.section}.executor=ray needs Ray, the [ray] extra: "
                    f"{RAY_EXTRA}; or use --config.{settings.section}.executor=local"
                    ) from None
  return ray


def _connect(ray, settings: ExecutorSettings, log) -> None:
  """ray.init for `settings.ray_address`; logs the cluster's nodes and resources."""
  address = settings.ray_address
  kwargs = dict(logging_level="WARNING", log_to_driver=True)
  if not address:
    kwargs["include_dashboard"] = False
  try:
    ray.init(address=address or None, **kwargs)
  except (ConnectionError, ValueError, RuntimeError) as e:
    where = f"the Ray cluster at {address!r}" if address else "a local Ray cluster"
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    raise UserError(f"cannot connect to {where} ({first}); start one with `ray start "
                    f"--head` or set {settings.section}.ray_address ('' starts a local one)"
                    ) from None
  nodes = [n for n in ray.nodes() if n.get("Alive")]
  total = ray.cluster_resources()
  log(f"ray: {len(nodes)} node(s) at {', '.join(sorted(n['NodeManagerAddress'] for n in nodes))}"
      f"; {total.get('CPU', 0):g} CPU, {total.get('GPU', 0):g} GPU; a task asks for "
      f"{settings.ray_cpus_per_task:g} CPU, {settings.ray_gpus_per_task:g} GPU, "
      f"{settings.ray_max_retries} retries")
  if (settings.ray_cpus_per_task > total.get("CPU", 0)
      or settings.ray_gpus_per_task > total.get("GPU", 0)):
    ray.shutdown()
    raise UserError(f"a task asks for {settings.ray_cpus_per_task:g} CPU and "
                    f"{settings.ray_gpus_per_task:g} GPU but the Ray cluster has "
                    f"{total.get('CPU', 0):g} CPU and {total.get('GPU', 0):g} GPU; lower "
                    f"{settings.section}.ray_cpus_per_task / ray_gpus_per_task")


def _run_on_ray(ray, fn, units, settings: ExecutorSettings, on_result, label) -> list:
  remote = ray.remote(num_cpus=settings.ray_cpus_per_task,
                      num_gpus=settings.ray_gpus_per_task,
                      max_retries=settings.ray_max_retries, retry_exceptions=False)(fn)
  refs = [remote.remote(unit) for unit in units]
  index = {ref: i for i, ref in enumerate(refs)}
  results = [None] * len(units)
  pending = list(refs)
  while pending:
    done, pending = ray.wait(pending, num_returns=1)
    i = index[done[0]]
    try:
      results[i] = ray.get(done[0])
    except ray.exceptions.RayTaskError as e:
      for ref in pending:
        ray.cancel(ref, force=True)
      cause = getattr(e, "cause", None)
      if isinstance(cause, UserError):
        raise cause from None
      raise e.as_instanceof_cause() from None
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
            ray.exceptions.TaskUnschedulableError) as e:
      for ref in pending:
        ray.cancel(ref, force=True)
      first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
      raise UserError(f"the Ray task of {label(units[i])} failed {settings.ray_max_retries + 1} "
                      f"time(s) ({type(e).__name__}: {first}); raise "
                      f"{settings.section}.ray_max_retries or check the worker's memory"
                      ) from None
    on_result(units[i], results[i])
  return results
