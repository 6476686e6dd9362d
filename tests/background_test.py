"""fd_jax/data/background.py: jobs in order on the writer thread, errors surfaced once,
`abort` drops what has not started; `enabled=False` runs jobs inline."""

import threading

import pytest

from fd_jax.data import background
from fd_jax.data import writers


def test_jobs_run_in_order_on_another_thread():
  seen, threads = [], set()
  w = background.BackgroundWriter()

  def job(i):
    seen.append(i)
    threads.add(threading.current_thread().name)

  for i in range(50):
    w.submit(job, i)
  w.wait()
  assert seen == list(range(50))
  assert threads == {"fd_jax-writer"}
  w.close()
  with pytest.raises(RuntimeError, match="closed"):
    w.submit(job, 0)


def test_the_first_error_is_raised_once_and_later_jobs_are_dropped():
  seen = []
  w = background.BackgroundWriter()
  boom = ValueError("disk on fire")

  def fail():
    raise boom

  w.submit(seen.append, 1)
  w.submit(fail)
  w.submit(seen.append, 2)
  with pytest.raises(ValueError) as info:
    w.wait()
  assert info.value is boom and seen == [1]
  w.check()  # raised once: a clean-up path calling close() again does not re-raise
  w.close()


def test_check_and_submit_raise_a_finished_jobs_error():
  gate = threading.Event()
  w = background.BackgroundWriter()
  w.submit(lambda: (_ for _ in ()).throw(KeyError("k")))
  w.submit(gate.set)  # dropped: the worker stopped at the error
  w._jobs.join()  # pylint: disable=protected-access  (let the worker finish, raise nothing)
  assert not gate.is_set()
  with pytest.raises(KeyError):
    w.submit(print)
  w.close()


def test_abort_drops_pending_jobs_and_waits_for_the_running_one():
  started, release, seen = threading.Event(), threading.Event(), []
  w = background.BackgroundWriter()

  def slow():
    started.set()
    release.wait(5)
    seen.append("slow")

  w.submit(slow)
  for i in range(10):
    w.submit(seen.append, i)
  started.wait(5)
  timer = threading.Timer(0.2, release.set)
  timer.start()
  w.abort()  # returns after `slow`, without running the rest
  assert seen == ["slow"]
  w.abort()  # twice is fine


def test_disabled_runs_inline_and_raises_at_once(tmp_path):
  w = background.BackgroundWriter(enabled=False)
  seen = []
  w.submit(seen.append, 1)
  assert seen == [1]
  with pytest.raises(ZeroDivisionError):
    w.submit(lambda: 1 / 0)
  w.close()


def test_a_failed_atomic_write_leaves_no_file(tmp_path):
  w = background.BackgroundWriter()
  path = str(tmp_path / "x.json")

  def half_then_fail(path):
    with writers.atomic_write(path, "w") as f:
      f.write("half of it")
      raise OSError(28, "No space left on device")

  w.submit(half_then_fail, path)
  with pytest.raises(OSError, match="No space"):
    w.close()
  assert list(tmp_path.iterdir()) == []
