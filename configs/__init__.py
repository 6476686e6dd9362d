"""fd_jax's configs: each module's `get_config(variants)` returns an ml_collections
ConfigDict. Programs load them with `--config configs/NAME.py[:variant,variant]`; configs
import each other as `from configs import default` (the repository root is on sys.path:
the programs in experiments/ and pytest put it there)."""

from typing import Callable

import ml_collections

__all__ = ["apply_variants"]


def apply_variants(config: ml_collections.ConfigDict, variants: str | None,
                   table: dict[str, Callable[[ml_collections.ConfigDict], None]]
                   ) -> ml_collections.ConfigDict:
  """Applies the comma-separated `variants` (names of `table`) to `config`, left to right."""
  for name in [v.strip() for v in (variants or "").split(",") if v.strip()]:
    if name not in table:
      raise ValueError(f"unknown config variant {name!r}; use one or more of "
                       f"{', '.join(table)}, comma-separated")
    table[name](config)
  return config
