"""The motion-action rule (SPEC §3.7): the 8-connected in-plane action that reduces the
target's offset from the image centre, or ``forward`` within tau_a on both axes."""

from __future__ import annotations

from schemas.vocab import MotionAction


def motion_action(dx: float, dy: float, tau_a: float) -> MotionAction:
    """Action for a target offset (dx, dy) in pixels (x right, y down) from the image centre."""
    horizontal = "right" if dx > tau_a else ("left" if dx < -tau_a else "")
    vertical = "down" if dy > tau_a else ("up" if dy < -tau_a else "")
    if not horizontal and not vertical:
        return MotionAction.FORWARD
    return MotionAction("_".join(part for part in (vertical, horizontal) if part))
