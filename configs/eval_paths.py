r"""The path protocol on fd_jax's synthetic suite: views that MOVE, where geometry shows.

  python experiments/evaluate.py --config configs/eval_paths.py --workdir runs/eval_paths
  python experiments/evaluate.py --config configs/eval_paths.py:smoke --workdir runs/ep
A pure yaw is a homography of I0 (no 3D scene can beat the exact warp there); a camera
that moves shows parallax and disocclusions. Each path of `eval.paths` ("name=spec",
named moves of fd_jax.completion.paths, in I0's camera frame, metres and degrees) is
evaluated at its steps: `flashdreamer` runs the full loop ALONG that path, the 2D
baselines warp I0 to each step (`warp_homography` by the rotation part only: it ignores
the translation). The suite's ray tracer writes the ground truth at every step
(WORKDIR/suite/poses/{key}/{scene}.jpg) on first use. Everything else (methods,
variants, shards, metrics, consistency) is as configs/eval_synthetic.py; its variants
combine here too. Tables: one block per path (docs/evaluation.md#the-path-protocol).
"""

import ml_collections

import configs
from configs import eval_replica20, eval_synthetic

PATHS = (
    "forward=forward:0.5:2",
    "backward=backward:0.5:2",
    "left=left:0.3:2",
    "right=right:0.3:2",
    "turn_forward=turn_right:20:1,forward:0.4:1",  # turn toward +x, then move forward
)


def get_config(variants: str | None = None) -> ml_collections.ConfigDict:
  """The path-protocol evaluation with `variants` (names of VARIANTS) applied."""
  c = eval_synthetic.get_config()
  c.eval.paths = PATHS
  c.methods = "flashdreamer,warp_depth_2d,warp_homography,r0_only"
  c.pipeline.output.path_video = "off"  # the evaluation renders its own views
  return configs.apply_variants(c, variants, VARIANTS)


def smoke(c: ml_collections.ConfigDict) -> None:
  """eval_synthetic's smoke (3 rooms at 300x170, 128x72 pipeline), every path, the four
  methods."""
  methods = c.methods
  eval_synthetic.smoke(c)
  c.methods = methods


VARIANTS = {"smoke": smoke, "paper": eval_replica20.paper}
