r"""Evaluates methods on a Replica-20-layout dataset: per-angle FID, KID, CLIP, PSNR, SSIM.

  python experiments/evaluate.py --config configs/eval_synthetic.py:smoke --workdir runs/es
  python experiments/evaluate.py --config configs/eval_replica20.py \
      --config.data.root=/data/replica20 --workdir runs/eval_replica20
Writes WORKDIR/results/{method}/{angle}/{scene}.png, table.json, table.md, plot.png
(see fd_jax/evaluation/runner.py and table.py); a re-run skips finished scenes (every
record is written atomically), and shards may share WORKDIR (docs/outputs.md).
  # one Ray task per (method, scene) on the cluster of this machine (docs/scaling.md):
  python experiments/evaluate.py ... --config.eval.executor=ray --config.eval.ray_address=auto
"""

from fd_jax import cli

ROOT = cli.repo_root(__file__)

_CONFIG = cli.define_config("configs/eval_synthetic.py")
_WORKDIR = cli.define_workdir(help_string="Output folder (shared by shards; resumable).")


def main(argv):
  cli.no_extra_args(argv)
  cli.check_workdir(_WORKDIR.value)
  # Imported here: a slip in the flags is answered before the ~2 s JAX import.
  from fd_jax.evaluation import runner as evaluation  # pylint: disable=import-outside-toplevel
  evaluation.run(_CONFIG.value, _WORKDIR.value)


if __name__ == "__main__":
  cli.run(main)
