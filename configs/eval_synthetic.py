r"""Evaluation on fd_jax's synthetic suite (20 seeded rooms in the Replica-20 layout).

  python experiments/evaluate.py --config configs/eval_synthetic.py --workdir runs/eval_synth
  python experiments/evaluate.py --config configs/eval_synthetic.py:smoke --workdir runs/es
The suite is written to `data.root` (default WORKDIR/suite) on first use and reused.
Everything else is as configs/eval_replica20.py (methods, variants, shards, metrics).
"""

import importlib.util
import os


def get_config(variant: str | None = None):
  """`variant`: None (20 rooms) or 'smoke' (3 smaller rooms, short runs; < 2 minutes)."""
  path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "eval_replica20.py")
  spec = importlib.util.spec_from_file_location("fd_jax_eval_replica20_config", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  c = module.get_config(variant)
  c.data.synthetic = True
  c.methods = "flashdreamer,flash3d_only,warp_inpaint_2d,no_optimise,const_depth,const_depth_no_align"
  if variant == "smoke":
    c.data.synthetic_count = 3
    c.data.synthetic_width, c.data.synthetic_height = 300, 170
    c.data.synthetic_supersample = 2
    c.methods = "flashdreamer,flash3d_only,warp_inpaint_2d"
  return c
