"""Reconstruction command and executed controller state (SPEC §3.8)."""

from __future__ import annotations

from pipeline.rules.timeline import Timeline
from schemas.vocab import NavigationState, ReconstructionAction, ReconstructionState

_ON = frozenset({NavigationState.PREPARE_STENOSIS_ENTRY, NavigationState.TRAVERSE_STENOSIS})
_OFF = frozenset({NavigationState.CONFIRM_STENOSIS_END, NavigationState.COMPLETED, NavigationState.TERMINATED})


def reconstruction_command(previous: ReconstructionState, new: ReconstructionState) -> ReconstructionAction:
    """The command target of a decision (SPEC §3.8): ``activate_3d`` exactly where s^r switches
    OFF -> ON, ``deactivate_3d`` where it switches ON -> OFF, else ``no_change``."""
    if previous is ReconstructionState.OFF and new is ReconstructionState.ON:
        return ReconstructionAction.ACTIVATE_3D
    if previous is ReconstructionState.ON and new is ReconstructionState.OFF:
        return ReconstructionAction.DEACTIVATE_3D
    return ReconstructionAction.NO_CHANGE


def transition_command(timeline: Timeline, frame: int) -> ReconstructionAction | None:
    """The command of an off-stride transition sample (SPEC §3.8): ``activate_3d`` on the
    reconstruction-start frame, ``deactivate_3d`` on the reconstruction-stop frame; None on
    every other frame, which is no transition sample."""
    if frame == timeline.reconstruction_start:
        return ReconstructionAction.ACTIVATE_3D
    if frame == timeline.reconstruction_stop:
        return ReconstructionAction.DEACTIVATE_3D
    return None


def executed_state(previous: ReconstructionState, state: NavigationState) -> ReconstructionState:
    """s^r follows the navigation state: ON while preparing entry and traversing, OFF from
    the distal end on, otherwise unchanged. The robot loop calls this with the parsed state."""
    if state in _ON:
        return ReconstructionState.ON
    if state in _OFF:
        return ReconstructionState.OFF
    return previous
