"""Open-loop scores (SPEC §4, Open-loop evaluation) of replayed episodes, and the rows the stage writes.

Semantic = exact match after removing whitespace over the strings of the reasoning field and
the per-step opening shape (one each per decision) and the episode report (one per episode);
Action = exact match of ``motion_action``. Also accuracy, the navigation-state accuracy per
annotated state, the report's accuracy per lesion class (presence, one per episode), the
action confusion matrix, the target the observation names (the stenosis opening, the lumen
or none: whether the policy sees which opening is in view) and the per-decision latency;
and, so a reader sees what the policy adds, the baselines on the same decisions: the Action
of an answer that is always ``forward``, the majority's observation target and navigation
state, and per lesion class the report accuracy of always the majority presence (chance
for the report heads).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.evaluation.open_loop import OpenLoopEpisode
from pipeline.rules.output_format import normalised
from pipeline.rules.reasoning import NAMED_TARGETS, named_target
from schemas.vocab import LesionClass, MotionAction, NavigationState


def _matches(found: str | None, expected: str) -> bool:
    return found is not None and normalised(found) == normalised(expected)


def scores(results: Sequence[OpenLoopEpisode], reasoning_trained: bool = True) -> dict[str, Any]:
    """Semantic, Action and the finer metrics, as percentages (0-100) and counts.

    A policy trained without reasoning (train.ablation.reasoning: false) has no Semantic score
    (None, the paper's '--'); its opening-shape and report accuracies are still given.
    """
    steps = [s for e in results for s in e.steps]
    if not steps:
        raise ValueError("no decisions to score")
    reasoning = [_matches(s.parsed.reasoning, s.target.reasoning) for s in steps]
    shape = [_matches(s.parsed.opening_shape, s.target.opening_shape) for s in steps]
    report = [e.predicted_report == e.target_report for e in results]
    action = [s.parsed.motion_action is s.target.motion_action for s in steps]
    state_total: Counter[NavigationState] = Counter(s.target.navigation_state for s in steps)
    state_right: Counter[NavigationState] = Counter(
        s.target.navigation_state for s in steps if s.parsed.navigation_state is s.target.navigation_state
    )
    semantic = reasoning + shape + report if reasoning_trained else []
    presence = {  # per lesion class: (predicted, target) presence of each episode's report
        c.value: (
            [getattr(e.predicted_report, c.value) for e in results],
            [getattr(e.target_report, c.value) for e in results],
        )
        for c in LesionClass
    }

    def percent(hits: Sequence[bool]) -> float:
        return round(100 * sum(hits) / len(hits), 2) if hits else 0.0

    named = [(named_target(s.target.reasoning), named_target(s.parsed.reasoning or "")) for s in steps]
    target_total = Counter(t for t, _ in named)

    return {
        "semantic": percent(semantic) if reasoning_trained else None,
        "action": percent(action),
        "reasoning": percent(reasoning) if reasoning_trained else None,
        "opening_shape": percent(shape),
        "report": percent(report),
        "report_per_class": {name: percent([p is t for p, t in zip(*pair)]) for name, pair in presence.items()},
        "navigation_state": percent([s.parsed.navigation_state is s.target.navigation_state for s in steps]),
        "valid_output": percent([s.parsed.valid for s in steps]),
        "per_navigation_state": {
            n.value: round(100 * state_right[n] / state_total[n], 2) for n in NavigationState if state_total[n]
        },
        "observation_target": (  # the target the observation names, against the label's
            {
                "accuracy": percent([t == p for t, p in named]),
                "per_target": {
                    t: percent([t == p for u, p in named if u == t]) for t in NAMED_TARGETS if target_total[t]
                },
                "confusion": {  # label -> predicted -> decisions
                    t: {p: sum(1 for u, q in named if (u, q) == (t, p)) for p in NAMED_TARGETS}
                    for t in NAMED_TARGETS
                    if target_total[t]
                },
            }
            if reasoning_trained
            else None
        ),
        "decisions": len(steps),
        "episodes": len(results),
        "baselines": {  # what answers that ignore the input score on the same decisions
            "always_forward_action": percent([s.target.motion_action is MotionAction.FORWARD for s in steps]),
            "majority_observation_target": percent([t == target_total.most_common(1)[0][0] for t, _ in named]),
            "majority_navigation_state": percent(
                [s.target.navigation_state is state_total.most_common(1)[0][0] for s in steps]
            ),
            "majority_report_per_class": {
                name: percent([t is Counter(target).most_common(1)[0][0] for t in target])
                for name, (_, target) in presence.items()
            },
        },
        "latency_s": {
            "mean": round(float(np.mean([s.latency_s for s in steps])), 4),
            "p95": round(float(np.percentile([s.latency_s for s in steps], 95)), 4),
        },
    }


def confusion_rows(results: Sequence[OpenLoopEpisode]) -> list[dict[str, str]]:
    """One (actual, predicted) row per decision for DVC's confusion template; unparsable is ``invalid``."""
    return [
        {
            "actual": s.target.motion_action.value,
            "predicted": s.parsed.motion_action.value if s.parsed.motion_action else "invalid",
        }
        for e in results
        for s in e.steps
    ]


def per_state_rows(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    return [{"navigation_state": n, "accuracy": v} for n, v in metrics["per_navigation_state"].items()]


def prediction_rows(results: Sequence[OpenLoopEpisode]) -> list[dict[str, Any]]:
    """Every decision's text and parse, for inspection (predictions.jsonl)."""
    return [
        {
            "episode_id": s.episode_id,
            "step": s.step,
            "target_action": s.target.motion_action.value,
            "predicted_action": s.parsed.motion_action.value if s.parsed.motion_action else None,
            "problems": list(s.parsed.problems),
            "text": s.parsed.text,
        }
        for e in results
        for s in e.steps
    ]
