"""Reconstruction command and executed controller state (SPEC §3.8)."""

from __future__ import annotations

from pipeline.rules.timeline import Timeline
from schemas.vocab import NavigationState, ReconstructionAction, ReconstructionState

_ON = frozenset({NavigationState.PREPARE_STENOSIS_ENTRY, NavigationState.TRAVERSE_STENOSIS})
_OFF = frozenset({NavigationState.CONFIRM_STENOSIS_END, NavigationState.COMPLETED, NavigationState.TERMINATED})


def reconstruction_action(timeline: Timeline, frame: int, next_frame: int) -> ReconstructionAction:
    """The target command of the sample covering frames [frame, next_frame): ``activate_3d``
    if the reconstruction-start event falls in it, ``deactivate_3d`` for reconstruction
    stop (start wins when both do), else ``no_change``."""
    if frame <= timeline.reconstruction_start < next_frame:
        return ReconstructionAction.ACTIVATE_3D
    if frame <= timeline.reconstruction_stop < next_frame:
        return ReconstructionAction.DEACTIVATE_3D
    return ReconstructionAction.NO_CHANGE


def executed_state(previous: ReconstructionState, state: NavigationState) -> ReconstructionState:
    """s^r follows the navigation state: ON while preparing entry and traversing, OFF from
    the distal end on, otherwise unchanged. The robot loop calls this with the parsed state."""
    if state in _ON:
        return ReconstructionState.ON
    if state in _OFF:
        return ReconstructionState.OFF
    return previous
