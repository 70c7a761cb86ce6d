"""Table I of the paper, from the stages' metrics: one row per policy (Semantic, Action, Esophag., Colon., Avg.).

Each ``metrics/robot_trial_<policy>.json`` carries its row (``table_i``, with Semantic and
Action taken from that policy's open-loop metrics when it has them) and the per-decision
latency of the policy and of the geometry worker; this module only lays them side by side
with the paper's reference row.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from schemas.atomic import atomic_path

PAPER_ROW = {"semantic": 95.2, "action": 83.4, "esophag": 88.9, "colon": 77.8, "avg": 86.3}  # SPEC §5
PAPER_LATENCY = "VLA 25.2 s, DA3 3.63 s per job (RTX A6000, KV cache off)"  # SPEC §5
_COLUMNS = ("semantic", "action", "esophag", "colon", "avg")


def _cell(value: float | None) -> str:
    return "--" if value is None else f"{value:.1f}"


def _latency(metrics: dict[str, Any]) -> str:
    parts = []
    for name in ("policy", "geometry"):
        stat = metrics["latency_s"][name]
        if stat["mean"] is not None:
            parts.append(f"{'decision' if name == 'policy' else 'geometry'} {stat['mean']:.3f} s (± {stat['std']:.3f})")
    return ", ".join(parts) or "--"


def results_markdown(trial_metrics: Sequence[dict[str, Any]]) -> str:
    """The Markdown table: the paper's row, then one row per policy with its trial count and latency."""
    lines = [
        "| Method | Semantic | Action | Esophag. | Colon. | Avg. | trials per procedure | latency per decision |",
        "|---|---|---|---|---|---|---|---|",
        "| StenoVLA-3D (paper, physical robot) | "
        + " | ".join(_cell(PAPER_ROW[c]) for c in _COLUMNS)
        + f" | 36 | {PAPER_LATENCY} |",
    ]
    for m in trial_metrics:
        row = m["table_i"]
        cells = " | ".join(_cell(row[c]) for c in _COLUMNS)
        lines.append(f"| {m['policy']} (simulated phantom) | {cells} | {m['trials_per_procedure']} | {_latency(m)} |")
    return "\n".join(lines) + "\n"


def write_results(metrics_paths: Sequence[Path], out: Path) -> str:
    """Read each policy's robot-trial metrics and write the table to ``out``; returns it."""
    metrics = []
    for path in metrics_paths:
        try:
            metrics.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read robot-trial metrics: {exc}") from exc
    table = results_markdown(metrics)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(table)
    return table
