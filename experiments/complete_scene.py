r"""Completes a 3D Gaussian scene from one image (FlashDreamer).

  python experiments/complete_scene.py --workdir runs/demo
  python experiments/complete_scene.py --config configs/default.py:smoke --workdir runs/smoke
  python experiments/complete_scene.py --workdir runs/mine \
      --config.input.image=room.jpg --config.input.depth=room_depth.npy \
      --config.input.hfov_deg=70 --config.caption.prompt="a living room"
"""

import logging
import sys

from absl import app, flags
from ml_collections import config_flags

from fd_jax.completion import pipeline
from fd_jax.errors import UserError

_CONFIG = config_flags.DEFINE_config_file("config", "configs/default.py", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Output folder.", required=True)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.getLogger("jax").setLevel(logging.WARNING)
  try:
    pipeline.run(_CONFIG.value, _WORKDIR.value)
  except UserError as e:
    print(f"error: {e}", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
  app.run(main)
