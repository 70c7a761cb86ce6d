"""The paper's zero-shot table (Table III) in Markdown, from the zero-shot stage's metrics.

One row per shift: Semantic and Action open loop on the test recordings re-simulated under the
shift, Esophag. and Colon. closed-loop success under it, and their mean; the paper's rows
(its physical robot and prerecorded sequences) beneath, for comparison only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pipeline.evaluation.table_i import HEADERS, md_row, md_rule, score_cells

PAPER_ROWS = {  # the paper's Table III (40 recorded test episodes, 36 trials per procedure)
    "texture": {"semantic": 77.0, "action": 62.2, "esophag": 55.6, "colon": 50.0, "avg": 61.2},
    "view": {"semantic": 91.1, "action": 77.8, "esophag": 83.3, "colon": 72.2, "avg": 81.1},
    "deformation": {"semantic": 66.1, "action": 63.9, "esophag": 69.4, "colon": 63.9, "avg": 65.8},
    "reflection": {"semantic": 90.7, "action": 81.0, "esophag": 77.8, "colon": 66.7, "avg": 79.1},
}
_NAMES = {"texture": "Texture Shift", "view": "View Shift", "deformation": "Deformation", "reflection": "Reflection"}
_FOOTNOTE = (
    "Zero-shot: the policy unchanged. Semantic and Action are open-loop scores on the test split's "
    "recordings re-simulated under the shift (the same phantoms and operator draws, labelled by the same "
    "rules from the shifted scene's annotations); Esophag. and Colon. are closed-loop success (%) of trials "
    "under the shift on the phantoms used for collection; '--': not evaluated. Shift strengths: params.yaml "
    "zero_shot. The paper's rows are from its physical robot, for comparison only."
)


def _name(shift: str) -> str:
    return _NAMES.get(shift, shift)


def zero_shot_table(metrics: Mapping[str, Any]) -> str:
    """This run's rows (its policy, decisions scored, trials per procedure), then the paper's."""
    method = metrics["policy"] + (f", {metrics['recipe']} recipe" if metrics.get("recipe") else "")
    lines = [
        md_row(["Shift", *HEADERS, "decisions", "trials per procedure"]),
        md_rule(8),
    ]
    for shift, m in metrics["shifts"].items():
        cells = [f"{_name(shift)} ({method}, simulated phantom)", *score_cells(m["row"])]
        lines.append(md_row([*cells, str(m["decisions"]), str(m["trials_per_procedure"])]))
    for shift, row in PAPER_ROWS.items():
        lines.append(md_row([f"{_name(shift)} (paper, StenoVLA-3D)", *score_cells(row), "40 episodes", "36"]))
    return "\n".join(lines) + "\n\n" + _FOOTNOTE + "\n"
