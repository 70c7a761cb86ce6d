"""Template reasoning R_k (SPEC §3.12): observation - interpretation - decision.

Built only from the labels of the decision's own frame and the episode's past, so it never
uses the future; the same inputs always give the same text. Spatial words come from a 3x3
grid around the image centre (a centre band of ``centre_fraction`` of the width / height on
each side), so a mirrored frame gets the mirrored words. The target's offset is rounded to
``labels.offset_quantum_px`` (20 px): exact pixels would make every reasoning string unique to
its frame, and Semantic (an exact match) a score no policy could earn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from schemas.vocab import InstanceClass, MotionAction, NavigationState, SafetyConstraint, TargetSource

_STATE = {
    NavigationState.EXPLORE_LUMEN: "exploring the lumen before the stenosis",
    NavigationState.ALIGN_STENOSIS: "the stenosis is confirmed; aligning with its opening",
    NavigationState.PREPARE_STENOSIS_ENTRY: "aligned; preparing to enter the stenosis with 3D reconstruction on",
    NavigationState.TRAVERSE_STENOSIS: "traversing the stenosis",
    NavigationState.CONFIRM_STENOSIS_END: "past the stenosis; confirming its distal end",
    NavigationState.COMPLETED: "back in the normal lumen; the procedure is complete",
    NavigationState.TERMINATED: "the procedure was terminated before completion",
}
_SAFETY = {
    SafetyConstraint.NONE: "no safety constraint",
    SafetyConstraint.AVOID_POLYP_CONTACT: "a polyp lies near the path, avoid contact",
    SafetyConstraint.KEEP_WALL_CLEARANCE: "the wall is too close, keep clearance",
    SafetyConstraint.WITHDRAW_POOR_VISIBILITY: "visibility is poor, withdraw",
}
_ACTION = {
    MotionAction.FORWARD: "advance forward",
    MotionAction.BACKWARD: "withdraw backward",
    MotionAction.STOP: "stop",
}
_NAMES = {
    InstanceClass.POLYP: "a polyp",
    InstanceClass.ULCER: "an ulcer",
    InstanceClass.STENOSIS: "the stenosis opening",
    InstanceClass.LUMEN: "the lumen",
}
NO_LESION = "no polyp or ulcer in view"
NO_TARGET = "no stenosis or lumen target in view"
OBSERVATION = "Observation: "
INTERPRETATION = "Interpretation: "
NAMED_TARGETS = ("stenosis", "lumen", "none")  # what an observation can name as the motion target (named_target)
MIRRORED_WORDS = {"left": "right", "right": "left", "upper": "lower", "lower": "upper"}


@dataclass(frozen=True)
class SeenInstance:
    """A visible reviewed instance: its class and hull centroid offset from the image centre."""

    instance_class: InstanceClass
    dx: float
    dy: float


def spatial_word(dx: float, dy: float, width: int, height: int, centre_fraction: float) -> str:
    """Where an offset lies: 'centre', 'left side', 'upper side', 'upper-right', ... (x right, y down)."""
    horizontal = "right" if dx > centre_fraction * width else ("left" if dx < -centre_fraction * width else "")
    vertical = "lower" if dy > centre_fraction * height else ("upper" if dy < -centre_fraction * height else "")
    if vertical and horizontal:
        return f"{vertical}-{horizontal}"
    return f"{vertical or horizontal} side" if vertical or horizontal else "centre"


def quantised(value: float, quantum: int) -> int:
    """``value`` rounded to the nearest multiple of ``quantum`` (halves away from zero)."""
    steps = math.floor(abs(value) / quantum + 0.5)
    return int(math.copysign(steps * quantum, value)) if steps else 0


def _offset(dx: float, dy: float, quantum: int) -> str:
    return f"({quantised(dx, quantum):+d}, {quantised(dy, quantum):+d}) px"


def action_phrase(action: MotionAction) -> str:
    return _ACTION.get(action) or "steer " + action.value.replace("_", "-")


def reasoning_text(
    seen: Sequence[SeenInstance],
    target_source: TargetSource,
    target_offset: tuple[float, float] | None,
    state: NavigationState,
    safety: SafetyConstraint,
    action: MotionAction,
    width: int,
    height: int,
    centre_fraction: float,
    offset_quantum_px: int,
) -> str:
    """R_k for one decision; the target's offset rounded to ``offset_quantum_px`` (SPEC §3.12)."""
    lesions = [s for s in seen if s.instance_class in (InstanceClass.POLYP, InstanceClass.ULCER)]
    parts = sorted(
        f"{_NAMES[s.instance_class]} at the {spatial_word(s.dx, s.dy, width, height, centre_fraction)}" for s in lesions
    ) or [NO_LESION]
    if target_offset is not None:
        dx, dy = target_offset
        name = _NAMES[InstanceClass.STENOSIS if target_source is TargetSource.STENOSIS else InstanceClass.LUMEN]
        where = spatial_word(dx, dy, width, height, centre_fraction)
        parts.append(f"{name} at the {where}, offset {_offset(dx, dy, offset_quantum_px)} from the image centre")
    else:
        parts.append(NO_TARGET)
    return (
        f"{OBSERVATION}{'; '.join(parts)}. "
        f"{INTERPRETATION}{_STATE[state]}; {_SAFETY[safety]}. "
        f"Decision: {action_phrase(action)}."
    )


def named_instances(reasoning: str) -> set[InstanceClass]:
    """The instance classes the observation part of an R_k names as in view (the inverse of
    :func:`reasoning_text`'s phrases; a generated text that breaks the template names none)."""
    observation = reasoning.partition("Observation:")[2].partition("Interpretation:")[0]
    parts = [part.strip() for part in observation.strip().rstrip(".").split(";")]
    return {c for c, name in _NAMES.items() for part in parts if part.startswith(f"{name} at the ")}


def lesion_clauses(reasoning: str) -> tuple[int, int] | None:
    """Where an R_k's observation says which polyps and ulcers are in view: the character span
    of its lesion clauses (or of ``no polyp or ulcer in view``), every clause before the
    target's, which the template always writes last; None for a text that breaks the template
    (an empty trace included)."""
    start = reasoning.find(OBSERVATION)
    end = reasoning.find(f". {INTERPRETATION}", start)
    if start < 0 or end < 0:
        return None
    start += len(OBSERVATION)
    target = reasoning.rfind("; ", start, end)
    return (start, target) if target >= 0 else None


def named_target(reasoning: str) -> str:
    """The motion target an R_k's observation names: ``stenosis`` (the opening), ``lumen``,
    or ``none`` (no target in view, or a text that breaks the template)."""
    named = named_instances(reasoning)
    if InstanceClass.STENOSIS in named:
        return "stenosis"
    return "lumen" if InstanceClass.LUMEN in named else "none"
