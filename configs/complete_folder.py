r"""Batch completion of a folder of photographs (experiments/complete_folder.py).

  python experiments/complete_folder.py --input_dir photos/ --output_dir runs/photos
  python experiments/complete_folder.py --config configs/complete_folder.py:smoke \
      --input_dir photos/ --output_dir runs/photos --config.pipeline.input.hfov_deg=70
  # one Ray task per photograph on a running cluster (docs/scaling.md):
  python experiments/complete_folder.py --input_dir photos/ --output_dir runs/photos \
      --config.batch.executor=ray --config.batch.ray_address=auto
Every pipeline field is under `pipeline` (configs/default.py); its variants (smoke, paper)
apply to it here.
"""

import ml_collections

import configs
from configs import default


def get_config(variants: str | None = None) -> ml_collections.ConfigDict:
  """The batch config with `variants` (names of VARIANTS, comma-separated) applied."""
  c = ml_collections.ConfigDict()
  # The settings of every photograph's run; `input.image` is set per photograph.
  c.pipeline = default.get_config()
  # One photograph at a time here, or one Ray task each: executor, ray_address,
  # ray_cpus_per_task, ray_gpus_per_task, ray_max_retries.
  c.batch = ml_collections.ConfigDict()
  default.add_executor_fields(c.batch)
  return configs.apply_variants(c, variants, VARIANTS)


def smoke(c: ml_collections.ConfigDict) -> None:
  """configs/default.py:smoke for every photograph (128x72, two poses)."""
  default.smoke(c.pipeline)


def paper(c: ml_collections.ConfigDict) -> None:
  """The published settings for every photograph (configs/default.py:paper)."""
  default.paper(c.pipeline)


VARIANTS = {"smoke": smoke, "paper": paper}
