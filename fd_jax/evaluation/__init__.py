"""Measuring results: image metrics (`metrics`), FID / KID (`distribution_metrics`),
feature extractors (`features`), multi-view consistency (`consistency`), the
depth-warp 2D baseline (`depth_warp`), the evaluation runner (`runner`) and its table
(`table`). `metrics` and `distribution_metrics` are pure and imported by the
pipeline; `runner` composes pipelines and is imported by nothing in the library."""
