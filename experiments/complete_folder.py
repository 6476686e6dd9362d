r"""Completes every photograph of a folder (FlashDreamer), serially or on a Ray cluster.

  python experiments/complete_folder.py --input_dir photos/ --output_dir runs/photos
  python experiments/complete_folder.py --config configs/complete_folder.py:smoke \
      --input_dir photos/ --output_dir runs/photos --config.batch.executor=ray
Writes OUTPUT_DIR/{stem}/ (one pipeline workdir per photograph, docs/outputs.md) and
OUTPUT_DIR/batch.json; a rerun skips the photographs whose run finished
(fd_jax/completion/batch.py, docs/scaling.md).
"""

from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

# pylint: disable=g-import-not-at-top,wrong-import-position
from fd_jax.completion import batch
from fd_jax.progress import ProgressLog
# pylint: enable=g-import-not-at-top,wrong-import-position

_CONFIG = cli.define_config("configs/complete_folder.py")
_INPUT = flags.DEFINE_string("input_dir", None, "Folder of photographs (jpg, png, ...).",
                             required=True)
_OUTPUT = flags.DEFINE_string("output_dir", None, "Output folder: one workdir per "
                              "photograph, resumable.", required=True)


def main(argv):
  cli.no_extra_args(argv)
  batch.run(_CONFIG.value, _INPUT.value, _OUTPUT.value, log=ProgressLog())


if __name__ == "__main__":
  cli.run(main)
