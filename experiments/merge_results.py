r"""Assembles table.json / table.md / plot.png from the shards of experiments/evaluate.py.

  python experiments/merge_results.py --workdir runs/eval --config configs/eval_replica20.py
Uses the config's methods, angles (or paths: configs/eval_paths.py) and FID extractor; every method must have a record
for the same scenes (a missing shard is named) unless --allow_partial.
"""

import os

from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

# pylint: disable=g-import-not-at-top,wrong-import-position
from fd_jax.errors import UserError
from fd_jax.evaluation import path_protocol, path_table
from fd_jax.evaluation import runner as evaluation
from fd_jax.evaluation import table as eval_table
# pylint: enable=g-import-not-at-top,wrong-import-position

_CONFIG = cli.define_config("configs/eval_synthetic.py")
_WORKDIR = cli.define_workdir(help_string="The evaluation workdir (shared by shards).")
_PARTIAL = flags.DEFINE_bool("allow_partial", False,
                             "Score each method on the scenes it has records for.")


def main(argv):
  cli.no_extra_args(argv)
  if not os.path.isdir(_WORKDIR.value):
    raise UserError(f"--workdir {_WORKDIR.value} is not a folder; give the evaluation workdir "
                    "that experiments/evaluate.py wrote")
  cli.check_workdir(_WORKDIR.value)
  config = _CONFIG.value
  methods = [m.name for m in evaluation.methods_from_config(config)]
  extractor = config.metrics.fid_extractor
  extractor = "inception_fid" if extractor == "auto" else (extractor or None)
  paths = path_protocol.eval_paths(config.eval)
  if paths:  # the path protocol (configs/eval_paths.py): no plot
    table = path_table.assemble(_WORKDIR.value, methods, paths, extractor=extractor,
                                allow_partial=_PARTIAL.value)
    path_table.write_table(_WORKDIR.value, table, extractor=extractor)
    print(f"wrote {_WORKDIR.value}/table.json, table.md, report.html")
    return
  table = eval_table.assemble(_WORKDIR.value, methods, config.eval.angles,
                              extractor=extractor, allow_partial=_PARTIAL.value)
  eval_table.write_table(_WORKDIR.value, table, extractor=extractor)
  print(f"wrote {_WORKDIR.value}/table.json, table.md, plot.png")


if __name__ == "__main__":
  cli.run(main)
