"""The FlashDreamer loop: predictors (`predictor`, `flash3d`), coverage masks
(`masking`), re-projection (`reproject`), depth alignment (`align`), merging
(`merge`), the merge optimisation (`optimise`, its losses `losses`), pose schedules
(`schedule`), camera paths of named moves (`paths`), the named stages (`stages`), the
stage objects of a run (`hosts`), its checks (`validation`) and capacity bounds
(`capacity`), the events it reports (`events`) to callbacks (`callbacks`: timing, outputs,
the log), their composition (`pipeline`) and the workdir outputs (`outputs`)."""
