"""The motion-action rule (SPEC §3.7): the 8-connected in-plane action that reduces the
target's offset from the image centre, or ``forward`` within tau_a on both axes."""

from __future__ import annotations

from schemas.vocab import STEERING_ACTIONS, ActionSource, MotionAction, TargetSource


def image_centre(width: int, height: int) -> tuple[float, float]:
    """The image centre the offsets are measured from: (W/2, H/2)."""
    return width / 2, height / 2


def centre_offset(x: float, y: float, width: int, height: int) -> tuple[float, float]:
    """A point's offset (dx, dy) in pixels from the image centre, x right, y down."""
    cx, cy = image_centre(width, height)
    return x - cx, y - cy


def motion_action(dx: float, dy: float, tau_a: float) -> MotionAction:
    """Action for a target offset (dx, dy) in pixels (x right, y down) from the image centre."""
    horizontal = "right" if dx > tau_a else ("left" if dx < -tau_a else "")
    vertical = "down" if dy > tau_a else ("up" if dy < -tau_a else "")
    if not horizontal and not vertical:
        return MotionAction.FORWARD
    return MotionAction("_".join(part for part in (vertical, horizontal) if part))


def labelled_action(
    offset: tuple[float, float] | None,
    target: TargetSource,
    teleop: MotionAction,
    recovering: bool,
    terminated: bool,
    tau_a: float,
) -> tuple[MotionAction, ActionSource]:
    """a_k and its label source, with the overrides of SPEC §3.7 in priority: termination gives
    ``stop``, a recovery interval ``backward``; otherwise the rule on the target's offset, or the
    logged teleoperation command when no target is annotated."""
    if terminated:
        return MotionAction.STOP, ActionSource.TERMINATION
    if recovering:
        return MotionAction.BACKWARD, ActionSource.RECOVERY
    if offset is None:
        return teleop, ActionSource.TELEOP
    return motion_action(offset[0], offset[1], tau_a), ActionSource(target.value)


def steering_offset(action: MotionAction, tau_a: float) -> tuple[float, float] | None:
    """The offset a steering action answers, two deadbands out on each axis it moves (x right,
    y down); None for forward, backward and stop. ``motion_action`` of it is ``action``, so a
    teleoperation command carried by an image transform is re-quantised by the same rule."""
    if action not in STEERING_ACTIONS:
        return None
    parts = action.value.split("_")
    dx = 2 * tau_a * (("right" in parts) - ("left" in parts))
    dy = 2 * tau_a * (("down" in parts) - ("up" in parts))
    return float(dx), float(dy)
