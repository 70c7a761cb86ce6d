"""Table I of the paper, from the stages' metrics: one row per policy (Semantic, Action, Esophag., Colon., Avg.).

Reads each ``metrics/robot_trial_<policy>.json`` and writes them side by side with the paper's
reference row (``pipeline.evaluation.table_i``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from pipeline.evaluation.table_i import results_table
from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError


class ResultsError(EndoCausalError, ValueError):
    """A robot-trial metrics file cannot be read."""


def write_results(metrics_paths: Sequence[Path], out: Path) -> str:
    """Read each policy's robot-trial metrics and write the table to ``out``; returns it."""
    metrics = []
    for path in metrics_paths:
        try:
            metrics.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise ResultsError(f"{path}: cannot read robot-trial metrics: {exc}") from exc
    table = results_table(metrics)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(table)
    return table
