"""The FlashDreamer loop: predictors (`predictor`, `flash3d`), coverage masks
(`masking`), re-projection (`reproject`), depth alignment (`align`), merging
(`merge`), the merge optimisation (`optimise`), pose schedules (`schedule`), camera
paths of named moves (`paths`), the named stages (`stages`), their composition
(`pipeline`) and the workdir outputs (`outputs`)."""
