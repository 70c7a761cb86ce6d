"""Table I of the paper (Semantic, Action, Esophag., Colon., Avg.) in Markdown, from robot-trial metrics.

Each robot-trial metrics document carries its row (``table_i``, Semantic and Action from that
policy's open-loop metrics when it has them) and the per-decision latency of the policy and of
the geometry worker. ``trial_table`` is one policy's table (the robot-trial stage's table.md),
``results_table`` every policy beside the paper's reference row (reports/table_i.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

PAPER_ROW = {"semantic": 95.2, "action": 83.4, "esophag": 88.9, "colon": 77.8, "avg": 86.3}  # SPEC §5
PAPER_LATENCY = "VLA 25.2 s, DA3 3.63 s per job (RTX A6000, KV cache off)"  # SPEC §5
_COLUMNS = ("semantic", "action", "esophag", "colon", "avg")
_HEADERS = ("Semantic", "Action", "Esophag.", "Colon.", "Avg.")


def _cells(row: Mapping[str, float | None]) -> list[str]:
    """The row's five scores (%) to one decimal, ``--`` where not evaluated."""
    return ["--" if row[c] is None else f"{row[c]:.1f}" for c in _COLUMNS]


def _line(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _rule(columns: int) -> str:
    return "|" + "---|" * columns


def _latency(metrics: Mapping[str, Any]) -> str:
    parts = []
    for name in ("policy", "geometry"):
        stat = metrics["latency_s"][name]
        if stat["mean"] is not None:
            parts.append(f"{'decision' if name == 'policy' else 'geometry'} {stat['mean']:.3f} s (± {stat['std']:.3f})")
    return ", ".join(parts) or "--"


def trial_table(metrics: Mapping[str, Any]) -> str:
    """One policy's Table I row under the paper's header, with what its columns mean."""
    n = metrics["trials_per_procedure"]
    return (
        f"{_line(['Policy', *_HEADERS])}\n{_rule(6)}\n{_line([metrics['policy'], *_cells(metrics['table_i'])])}\n\n"
        f"Esophag. and Colon.: closed-loop success (%) over {n} simulated trials per procedure; "
        f"Semantic and Action: open-loop scores on the recorded test episodes ('--': not evaluated).\n"
    )


def results_table(trial_metrics: Sequence[Mapping[str, Any]]) -> str:
    """The paper's row, then one row per policy with its trial count and latency."""
    lines = [
        _line(["Method", *_HEADERS, "trials per procedure", "latency per decision"]),
        _rule(8),
        _line(["StenoVLA-3D (paper, physical robot)", *_cells(PAPER_ROW), "36", PAPER_LATENCY]),
    ]
    for m in trial_metrics:
        cells = _cells(m["table_i"])
        lines.append(_line([f"{m['policy']} (simulated phantom)", *cells, str(m["trials_per_procedure"]), _latency(m)]))
    return "\n".join(lines) + "\n"
