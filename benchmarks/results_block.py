"""A benchmark's `--results FILE`: its table written into FILE between the benchmark's
markers (`<!-- name:begin -->` ... `<!-- name:end -->`), with a provenance line (date,
commit, command and, on request, the load average), atomically."""

from __future__ import annotations

import datetime
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def write(path: str, begin: str, end: str, lines: list[str], *, program: str,
          load: bool = False) -> None:
  """Replaces the block between `begin` and `end` of `path` with `lines`; `program` is
  the benchmark's file name (for the command line quoted)."""
  text = open(path, encoding="utf-8").read()
  if begin not in text or end not in text:
    raise SystemExit(f"error: {path} has no {begin} ... {end} block to write the table into")
  commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip() or "unknown"
  command = f"python benchmarks/{program} " + " ".join(sys.argv[1:])
  stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
  where = f"at commit {commit}"
  if load:
    where += " (load average after: " + ", ".join(f"{v:.1f}" for v in os.getloadavg()) + ")"
  block = "\n".join([begin, f"Measured {stamp} {where} with `{command}`.", "", *lines, end])
  head, rest = text.split(begin, 1)
  tmp = path + ".tmp"
  with open(tmp, "w", encoding="utf-8") as f:
    f.write(head + block + rest.split(end, 1)[1])
  os.replace(tmp, path)
