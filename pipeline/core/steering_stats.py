"""How much a set of decisions asks a policy to steer: motion actions, the share of the eight
steering actions (overall and per navigation state) and the target's offset from the image
centre against tau_a (meta/stats.json, the dataset card, the sample's steering test)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np

from pipeline.rules.action import centre_offset
from schemas.records import Decision
from schemas.vocab import STEERING_ACTIONS, MotionAction, NavigationState

OFFSET_BIN_PX = 10
"""Width of the target-offset histogram bins."""
QUANTILES = {"median": 0.5, "p90": 0.9, "p99": 0.99}
"""The quantiles of the Chebyshev target offset that stats.json and the card report."""


def share(part: int, whole: int) -> float | None:
    return round(part / whole, 4) if whole else None


def bin_range(edges: Collection[int]) -> range:
    """The lower edges of every OFFSET_BIN_PX bin from the lowest of ``edges`` to the highest (none if empty)."""
    return range(min(edges, default=0), max(edges, default=-OFFSET_BIN_PX) + OFFSET_BIN_PX, OFFSET_BIN_PX)


def _histogram(values: Sequence[float]) -> list[dict[str, int]]:
    """Counts per bin [px, px + OFFSET_BIN_PX), every bin from the lowest occupied one to the highest."""
    bins = Counter(int(v // OFFSET_BIN_PX) * OFFSET_BIN_PX for v in values)
    return [{"px": edge, "count": bins[edge]} for edge in bin_range(bins)]


def target_offset(decisions: Sequence[Decision], tau_a: float) -> dict[str, Any]:
    """Histograms of the target centroid's offset from the image centre (``centre_offset``) and of
    its Chebyshev norm max(|dx|, |dy|), its quantiles and how many exceed tau_a; decisions without a target apart."""
    offsets = [
        centre_offset(d.target_cx, d.target_cy, d.image_width, d.image_height)
        for d in decisions
        if d.target_cx is not None and d.target_cy is not None
    ]
    chebyshev = [max(abs(dx), abs(dy)) for dx, dy in offsets]
    beyond = sum(c > tau_a for c in chebyshev)
    return {
        "bin_px": OFFSET_BIN_PX,
        "with_target": len(offsets),
        "no_target": len(decisions) - len(offsets),
        "dx": _histogram([dx for dx, _ in offsets]),
        "dy": _histogram([dy for _, dy in offsets]),
        "chebyshev": _histogram(chebyshev),
        "chebyshev_px": {
            name: round(float(np.quantile(chebyshev, q)), 3) if chebyshev else None for name, q in QUANTILES.items()
        },
        "beyond_tau_a": {"count": beyond, "share": share(beyond, len(offsets))},
    }


def steering_stats(decisions: Sequence[Decision], tau_a: float) -> dict[str, Any]:
    """Motion actions, the share of steering actions (overall and per navigation state) and target offsets."""
    actions = Counter(d.motion_action for d in decisions)
    states = Counter(d.navigation_state for d in decisions)
    steered = Counter(d.navigation_state for d in decisions if d.motion_action in STEERING_ACTIONS)
    return {
        "decisions": len(decisions),
        "motion_action": {
            a.value: {"count": actions[a], "share": share(actions[a], len(decisions))} for a in MotionAction
        },
        "steering_share": share(sum(steered.values()), len(decisions)),
        "steering_by_state": {
            n.value: {"decisions": states[n], "steering": steered[n], "share": share(steered[n], states[n])}
            for n in NavigationState
        },
        "target_offset": target_offset(decisions, tau_a),
    }
