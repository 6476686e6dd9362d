r"""Completes a 3D Gaussian scene from one image (FlashDreamer).

  python experiments/complete_scene.py --workdir runs/demo
  python experiments/complete_scene.py --config configs/default.py:smoke --workdir runs/smoke
  python experiments/complete_scene.py --workdir runs/mine \
      --config.input.image=room.jpg --config.input.depth=room_depth.npy \
      --config.input.hfov_deg=70 --config.caption.prompt="a living room"

A successful run replaces WORKDIR as a whole; a folder that holds something else is
refused unless --overwrite (it is moved aside). See docs/outputs.md.
"""

from fd_jax import cli

ROOT = cli.repo_root(__file__)

_CONFIG = cli.define_config("configs/default.py")
_WORKDIR = cli.define_workdir()
_OVERWRITE = cli.define_overwrite()


def main(argv):
  cli.no_extra_args(argv)
  cli.check_workdir(_WORKDIR.value)
  # Imported here: a slip in the flags is answered before the ~2 s JAX import.
  from fd_jax.completion import pipeline  # pylint: disable=import-outside-toplevel
  pipeline.run(_CONFIG.value, _WORKDIR.value, overwrite=_OVERWRITE.value)


if __name__ == "__main__":
  cli.run(main)
