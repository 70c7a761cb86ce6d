"""The paper's tables from the stages' metrics.

Table I: one row per policy (Semantic, Action, Esophag., Colon., Avg.) from each
``metrics/robot_trial_<policy>.json``, beside the paper's reference row
(``pipeline.evaluation.table_i``). The ablation table: one row per ``train.ablation`` setting,
of the trained policies one ``dvc repro`` ran, or from the DVC experiments (``dvc exp show
--json``; ``pipeline.evaluation.ablation_table``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.evaluation.ablation_table import ablation_table, dag_runs, runs_table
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


def write_results(
    metrics_paths: Sequence[Path],
    out: Path,
    open_loop: Mapping[str, Path] | None = None,
    ablation_out: Path | None = None,
) -> str:
    """Read each policy's robot-trial metrics (and the evaluation metrics of the policies scored open
    loop only, by name) and write the table to ``out``; returns it. With ``ablation_out``, also the
    ablation table of the trained policies among them (the rows this run made)."""
    metrics = [_read(path, "robot-trial metrics") for path in metrics_paths]
    evaluated = [(name, _read(path, "open-loop metrics")) for name, path in (open_loop or {}).items()]
    table = results_table(metrics, evaluated)
    if ablation_out is not None:
        source = (
            "the settings this `dvc repro` trained (stenovla: train.ablation; endovla: train.endovla); "
            "the other rows are DVC experiments, gathered by `endocausal results-ablation`"
        )
        _write(ablation_out, runs_table(dag_runs(metrics), source))
    _write(out, table)
    return table


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_ablation_table(listings: Sequence[tuple[str, str]], out: Path) -> str:
    """The ablation table of the experiments in ``listings`` written to ``out``; returns it.

    Each listing is (the text ``dvc exp show --json`` printed, where it was read from): several
    listings, from other workspaces or machines, are read as one."""
    experiments: list[Any] = []
    for text, source in listings:
        try:
            listing = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ResultsError(f"{source}: not the JSON of dvc exp show --json: {exc}") from exc
        if not isinstance(listing, list):
            raise ResultsError(f"{source}: expected the list dvc exp show --json prints, got {type(listing).__name__}")
        experiments += listing
    table = ablation_table(experiments)
    _write(out, table)
    return table
