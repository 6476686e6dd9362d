r"""Evaluation on fd_jax's synthetic suite (20 seeded rooms in the Replica-20 layout).

  python experiments/evaluate.py --config configs/eval_synthetic.py --workdir runs/eval_synth
  python experiments/evaluate.py --config configs/eval_synthetic.py:smoke --workdir runs/es
The suite is written to `data.root` (default WORKDIR/suite) on first use and reused.
Everything else is as configs/eval_replica20.py (methods, variants, shards, metrics); its
variants (smoke, paper) combine here too.
"""

import ml_collections

import configs
from configs import eval_replica20


def get_config(variants: str | None = None) -> ml_collections.ConfigDict:
  """The synthetic-suite evaluation with `variants` (names of VARIANTS) applied."""
  c = eval_replica20.get_config()
  c.data.synthetic = True
  c.methods = "flashdreamer,r0_only,warp_inpaint_2d,no_optimise,const_depth,const_depth_no_align"
  return configs.apply_variants(c, variants, VARIANTS)


def smoke(c: ml_collections.ConfigDict) -> None:
  """3 smaller rooms (300x170), three methods; under 2 minutes."""
  eval_replica20.smoke(c)
  c.data.synthetic_count = 3
  c.data.synthetic_width, c.data.synthetic_height = 300, 170
  c.data.synthetic_supersample = 2
  c.methods = "flashdreamer,r0_only,warp_inpaint_2d"


VARIANTS = {"smoke": smoke, "paper": eval_replica20.paper}
