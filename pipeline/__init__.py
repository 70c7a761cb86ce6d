"""EndoCausal pipeline: one module per DVC stage, the paper's rules in ``pipeline.rules``."""
