"""Measuring results: image metrics (`metrics`), FID / KID (`distribution_metrics`),
feature extractors (`features`), the evaluation runner (`runner`) and its table
(`table`). `metrics` and `distribution_metrics` are pure and imported by the
pipeline; `runner` composes pipelines and is imported by nothing in the library."""
