"""The test session's JAX compilation cache (tests/conftest.py): no per-write eviction
scan, and the once-per-session pruning that keeps the folder under its limit."""

import os

import pytest

import conftest


def _write(folder, name, size, mtime):
  path = os.path.join(folder, name)
  with open(path, "wb") as f:
    f.write(b"x" * size)
  os.utime(path, ns=(mtime, mtime))


def test_the_session_does_not_turn_on_jaxs_per_write_eviction():
  # With a size limit JAX lists, stats and reads every entry under a cross-process lock
  # on every write (quadratic over a cold suite); the session prunes once instead.
  if conftest.USER_CACHE_LIMIT:
    pytest.skip("JAX_COMPILATION_CACHE_MAX_SIZE was set by the caller")
  assert "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ
  assert os.environ["JAX_COMPILATION_CACHE_DIR"]


def test_prune_deletes_the_oldest_entries_until_the_rest_fit(tmp_path):
  for i, size in enumerate([300, 200, 100, 400]):  # entry i written at time i
    _write(tmp_path, f"e{i}-cache", size, (i + 1) * 10**9)
  deleted = conftest.prune_compile_cache(str(tmp_path), limit_bytes=550)
  assert deleted == ["e0-cache", "e1-cache"]  # 1000 -> 700 -> 500 bytes
  assert sorted(os.listdir(tmp_path)) == ["e2-cache", "e3-cache"]


def test_prune_leaves_a_folder_under_its_limit_and_a_missing_one_alone(tmp_path):
  _write(tmp_path, "a-cache", 100, 10**9)
  assert conftest.prune_compile_cache(str(tmp_path), limit_bytes=100) == []
  assert os.listdir(tmp_path) == ["a-cache"]
  assert conftest.prune_compile_cache(str(tmp_path / "missing")) == []
