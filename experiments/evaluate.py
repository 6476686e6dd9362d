r"""Evaluates methods on a Replica-20-layout dataset: per-angle FID, KID, CLIP, PSNR, SSIM.

  python experiments/evaluate.py --config configs/eval_synthetic.py:smoke --workdir runs/es
  python experiments/evaluate.py --config configs/eval_replica20.py \
      --config.data.root=/data/replica20 --workdir runs/eval_replica20
Writes WORKDIR/results/{method}/{angle}/{scene}.png, table.json, table.md, plot.png
(see fd_jax/evaluation.py and fd_jax/eval_table.py); a re-run skips finished scenes.
"""

import logging
import sys

from absl import app, flags
from ml_collections import config_flags

from fd_jax.errors import UserError
from fd_jax.evaluation import runner as evaluation

_CONFIG = config_flags.DEFINE_config_file("config", "configs/eval_synthetic.py",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Output folder.", required=True)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.getLogger("jax").setLevel(logging.WARNING)
  try:
    evaluation.run(_CONFIG.value, _WORKDIR.value)
  except UserError as e:
    print(f"error: {e}", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
  app.run(main)
