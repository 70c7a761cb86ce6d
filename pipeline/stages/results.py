"""The paper's tables from the stages' metrics.

Table I: one row per policy (Semantic, Action, Esophag., Colon., Avg.) from each
``metrics/robot_trial_<policy>.json``, beside the paper's reference row
(``pipeline.evaluation.table_i``). The ablation table: one row per ``train.ablation`` setting
from the DVC experiments (``dvc exp show --json``; ``pipeline.evaluation.ablation_table``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.evaluation.ablation_table import ablation_table
from pipeline.evaluation.table_i import results_table
from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError


class ResultsError(EndoCausalError, ValueError):
    """A robot-trial metrics file or the experiments' listing cannot be read."""


def _read(path: Path, what: str) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read {what}: {exc}") from exc


def write_results(metrics_paths: Sequence[Path], out: Path, open_loop: Mapping[str, Path] | None = None) -> str:
    """Read each policy's robot-trial metrics (and the evaluation metrics of the policies scored open
    loop only, by name) and write the table to ``out``; returns it."""
    metrics = [_read(path, "robot-trial metrics") for path in metrics_paths]
    evaluated = [(name, _read(path, "open-loop metrics")) for name, path in (open_loop or {}).items()]
    table = results_table(metrics, evaluated)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(table)
    return table


def write_ablation_table(exp_show: str, source: str, out: Path) -> str:
    """The ablation table of the experiments in ``exp_show`` (the text ``dvc exp show --json`` printed,
    read from ``source``) written to ``out``; returns it."""
    try:
        experiments = json.loads(exp_show)
    except json.JSONDecodeError as exc:
        raise ResultsError(f"{source}: not the JSON of dvc exp show --json: {exc}") from exc
    if not isinstance(experiments, list):
        raise ResultsError(f"{source}: expected the list dvc exp show --json prints, got {type(experiments).__name__}")
    table = ablation_table(experiments)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(table)
    return table
