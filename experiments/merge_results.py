r"""Assembles table.json / table.md / plot.png from the shards of experiments/evaluate.py.

  python experiments/merge_results.py --workdir runs/eval --config configs/eval_replica20.py
Uses the config's methods, angles and FID extractor; every method must have a record
for the same scenes (a missing shard is named) unless --allow_partial.
"""

import sys

from absl import app, flags
from ml_collections import config_flags

from fd_jax.errors import UserError
from fd_jax.evaluation import runner as evaluation
from fd_jax.evaluation import table as eval_table

_CONFIG = config_flags.DEFINE_config_file("config", "configs/eval_synthetic.py",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "The evaluation workdir (shared by shards).",
                               required=True)
_PARTIAL = flags.DEFINE_bool("allow_partial", False,
                             "Score each method on the scenes it has records for.")


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  config = _CONFIG.value
  try:
    methods = [m.name for m in evaluation.methods_from_config(config)]
    extractor = config.metrics.fid_extractor
    extractor = "inception_fid" if extractor == "auto" else (extractor or None)
    table = eval_table.assemble(_WORKDIR.value, methods, config.eval.angles,
                                extractor=extractor, allow_partial=_PARTIAL.value)
    eval_table.write_table(_WORKDIR.value, table, extractor=extractor)
  except UserError as e:
    print(f"error: {e}", file=sys.stderr)
    sys.exit(2)
  print(f"wrote {_WORKDIR.value}/table.json, table.md, plot.png")


if __name__ == "__main__":
  app.run(main)
