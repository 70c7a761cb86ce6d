"""train_continuous stage: the continuous-action baseline (Table I's pi0.5 row; training/continuous.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from schemas.atomic import atomic_path
from training.config import TrainParams
from training.continuous import save_continuous, train_continuous


def train_continuous_stage(data: Path, out: Path, metrics: Path, train: TrainParams) -> dict[str, Any]:
    """Fit the regressor on ``data``'s training split, choose its deadband, write the checkpoint
    ``out`` and the metrics JSON ``metrics``; returns the metrics."""
    run = train_continuous(data, train.prompt, train.continuous, train.seed)
    save_continuous(run, out)
    metrics.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(metrics) as tmp:
        tmp.write_text(json.dumps(run.metrics, indent=2, sort_keys=True) + "\n")
    return run.metrics
