"""Table I of the paper (Semantic, Action, Esophag., Colon., Avg.) in Markdown, from robot-trial metrics.

Each robot-trial metrics document carries its Table I row (``table_i``: Semantic and Action from
that policy's open-loop metrics when it has them, success on the ``seen`` phantoms, those used for
collection), its generalisation row (``generalisation``: success on the ``unseen`` phantoms), the
failures by primary cause of each set, and the per-decision latency of the policy and of the
geometry worker. ``trial_table`` is one policy's tables (the robot-trial stage's table.md),
``results_table`` every policy beside the paper's rows (reports/table_i.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

PAPER_ROW = {"semantic": 95.2, "action": 83.4, "esophag": 88.9, "colon": 77.8, "avg": 86.3}  # SPEC §5
PAPER_LATENCY = "VLA 25.2 s, DA3 3.63 s per job (RTX A6000, KV cache off)"  # SPEC §5
PAPER_BASELINES = (  # the paper's Table I baselines (physical robot, 36 trials per procedure) and their latency
    ("EndoVLA*", {"semantic": 80.2, "action": 67.3, "esophag": 50.0, "colon": 55.6, "avg": 63.3}, "35.12 s"),
    ("pi0.5", {"semantic": None, "action": 55.2, "esophag": 33.3, "colon": 22.2, "avg": 36.9}, "1.45 s"),
)
COLUMNS = ("semantic", "action", "esophag", "colon", "avg")
HEADERS = ("Semantic", "Action", "Esophag.", "Colon.", "Avg.")
_SUCCESS = ("esophag", "colon", "avg")
_SETS = ("seen", "unseen")
_CAUSES = ("detection", "reasoning", "navigation", "reporting")
_FOOTNOTE = (
    "Table I: Esophag. and Colon. are closed-loop success (%) on the phantoms used for collection "
    "(the sample's recordings, each trial from the phantom's entrance pose with its own tip drift and "
    "noise: the paper's protocol); Semantic and Action are open-loop scores on the recorded test episodes "
    "('--': not evaluated); Avg. is the mean of the scores a row has. "
    "Generalisation: closed-loop success (%) on phantoms the sample never used (simulation only; the paper "
    "reports none)."
)
_PAPER_NOTE = (
    " The paper's rows are from its physical robot, for comparison only; endovla is its EndoVLA* "
    "(the same backbone without geometry fusion or memory), continuous its pi0.5 treatment."
)
_OPEN_LOOP_NOTE = (
    " A row 'open loop only' is a policy without language (the continuous baseline, the paper's pi0.5 "
    "treatment): no trials, since it can neither name lesions nor report, which the trial criteria ask."
)


def row_average(row: Mapping[str, float | None]) -> float | None:
    """The paper's unweighted mean of the metrics a row has."""
    scored = [v for v in row.values() if v is not None]
    return round(sum(scored) / len(scored), 2) if scored else None


def score_cells(row: Mapping[str, float | None], columns: Sequence[str] = COLUMNS) -> list[str]:
    """The row's scores (%) to one decimal, ``--`` where not evaluated."""
    return ["--" if row[c] is None else f"{row[c]:.1f}" for c in columns]


def _method(metrics: Mapping[str, Any]) -> str:
    """The policy, with the recipe that trained it (``train.recipe``) and the point-map backend of its
    geometry (``pointmaps.backend``) where it has them: a row per backend, as the paper's Steno-DAC
    and Steno-VGGT rows."""
    parts = [metrics["policy"]]
    if metrics.get("recipe"):
        parts.append(f"{metrics['recipe']} recipe")
    if metrics.get("point_maps"):
        parts.append(f"{metrics['point_maps']} point maps")
    return ", ".join(parts)


def md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def md_rule(columns: int) -> str:
    return "|" + "---|" * columns


def _latency(metrics: Mapping[str, Any]) -> str:
    parts = []
    for name in ("policy", "geometry"):
        stat = metrics["latency_s"][name]
        if stat["mean"] is not None:
            parts.append(f"{'decision' if name == 'policy' else 'geometry'} {stat['mean']:.3f} s (± {stat['std']:.3f})")
    return ", ".join(parts) or "--"


def _generalisation(trial_metrics: Sequence[Mapping[str, Any]], label: str) -> list[str]:
    """The unseen-phantom success of each policy."""
    lines = [md_row([label, "Esophag.", "Colon.", "Avg.", "trials per procedure"]), md_rule(5)]
    for m in trial_metrics:
        n = m["unseen"]["trials_per_procedure"]
        lines.append(md_row([m["policy"], *score_cells(m["generalisation"], _SUCCESS), str(n)]))
    return lines


def _failures(metrics: Mapping[str, Any]) -> list[str]:
    """Failed trials by primary cause, per set and procedure."""
    lines = [md_row(["Set", "Procedure", "trials", "success (%)", *_CAUSES]), md_rule(4 + len(_CAUSES))]
    for trial_set in _SETS:
        m = metrics[trial_set]
        for organ, rate in m["success"].items():
            causes = [str(m["failures"][organ][c]) for c in _CAUSES]
            success = "--" if rate is None else f"{rate:.1f}"
            lines.append(md_row([trial_set, organ, str(m["trials_per_procedure"]), success, *causes]))
    return lines


def trial_table(metrics: Mapping[str, Any]) -> str:
    """One policy's Table I row under the paper's header, its generalisation row, and its failures by cause."""
    lines = [
        md_row(["Policy", *HEADERS, "trials per procedure"]),
        md_rule(7),
        md_row([_method(metrics), *score_cells(metrics["table_i"]), str(metrics["seen"]["trials_per_procedure"])]),
        "",
        *_generalisation([metrics], "Generalisation (unseen phantoms)"),
        "",
        *_failures(metrics),
    ]
    return "\n".join(lines) + "\n\n" + _FOOTNOTE + "\n"


def results_table(
    trial_metrics: Sequence[Mapping[str, Any]], open_loop: Sequence[tuple[str, Mapping[str, Any]]] = ()
) -> str:
    """Table I (the paper's rows, then one row per policy with its trial count and latency, then the
    policies scored open loop only, from their evaluation metrics) and the generalisation table (each
    policy with trials on the unseen phantoms), with the footnote saying which is which."""
    lines = [
        md_row(["Method", *HEADERS, "trials per procedure", "latency per decision"]),
        md_rule(8),
        md_row(["StenoVLA-3D (paper, physical robot)", *score_cells(PAPER_ROW), "36", PAPER_LATENCY]),
        *(md_row([f"{name} (paper, physical robot)", *score_cells(row), "36", t]) for name, row, t in PAPER_BASELINES),
    ]
    for m in trial_metrics:
        cells = score_cells(m["table_i"])
        n = str(m["seen"]["trials_per_procedure"])
        lines.append(md_row([f"{_method(m)} (simulated phantom)", *cells, n, _latency(m)]))
    for name, m in open_loop:
        row = {"semantic": m["semantic"], "action": m["action"], "esophag": None, "colon": None}
        latency = f"decision {m['latency_s']['mean']:.3f} s (open loop)"
        lines.append(md_row([f"{name} (open loop only)", *score_cells(row | {"avg": row_average(row)}), "--", latency]))
    lines += ["", *_generalisation(trial_metrics, "Generalisation (unseen phantoms)")]
    note = _OPEN_LOOP_NOTE if open_loop else ""
    return "\n".join(lines) + "\n\n" + _FOOTNOTE + note + _PAPER_NOTE + "\n"
