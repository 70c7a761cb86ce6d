"""A scripted teleoperator that drives whole episodes through the phases of SPEC §3.6.

It sees what an operator sees (the rendered frame and, standing in for their eyes, its
ground-truth masks) and drives the tip with the 11 discrete actions: explore the lumen,
optionally inspect a lesion, align with the stenosis, prepare entry, traverse, confirm
the distal end, return to the normal lumen and stop. It withdraws (``backward``) when the
view degrades or the wall comes too close, and a share of episodes is aborted after entry
(incomplete termination). It logs the episode's events as an annotator would mark them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, auto

import numpy as np

from pipeline.config import SampleParams, TeleopParams
from pipeline.phantom.anatomy import Anatomy
from pipeline.phantom.progress import (
    WALL_RECOVERY_FRAMES,
    entered,
    past_stenosis,
    ready_for_entry,
    stenosis_confirmed,
    wall_too_close,
)
from pipeline.phantom.render import FIRST_POLYP, LUMEN, STENOSIS
from pipeline.phantom.simulator import SimulatorView
from pipeline.rules.action import motion_action
from schemas.vocab import EventType, MotionAction, RecoveryKind, Termination

MIN_TARGET_PX = 40  # a target region smaller than this is not steered at
INSPECT_MIN_FRACTION = 0.01
INSPECT_DECISIONS = 10  # the most decisions an inspection may take
DISTAL_TO_STOP_FRAMES = 10
ABORT_BACKWARD_FRAMES = 12


class EpisodeFailed(RuntimeError):
    """The episode could not reach stenosis entry within the frame budget."""


class Phase(Enum):
    PRE_USABLE = auto()
    EXPLORE = auto()
    INSPECT = auto()
    ALIGN = auto()
    PREPARE = auto()
    TRAVERSE = auto()
    DISTAL = auto()
    RETURN = auto()
    ABORT = auto()
    STOPPING = auto()
    DONE = auto()


@dataclass(frozen=True)
class EpisodePlan:
    """The random choices of one episode, drawn once up front."""

    usable_frame: int
    incomplete: bool
    abort_after_frames: int
    inspect: bool
    distal_confirmation: bool
    smear_start: int | None  # poor-visibility episode (lens smeared), None for none
    smear_frames: int

    @classmethod
    def draw(cls, rng: np.random.Generator, sample: SampleParams, teleop: TeleopParams) -> "EpisodePlan":
        lo, hi = teleop.usable_view_frames
        smear = rng.random() < sample.recovery_probability
        return cls(
            usable_frame=int(rng.integers(lo, hi + 1)),
            incomplete=bool(rng.random() < sample.incomplete_fraction),
            abort_after_frames=int(rng.integers(8, 24)),
            inspect=bool(rng.random() < sample.inspect_probability),
            distal_confirmation=bool(rng.random() < sample.distal_confirmation_probability),
            smear_start=int(rng.integers(60, 160)) if smear else None,
            smear_frames=int(rng.integers(8, 16)),
        )

    def haze(self, frame: int) -> float:
        """Lens haze of a frame: fogged until the usable view, smeared in the smear window."""
        if frame < self.usable_frame:
            return 1.0 - 0.8 * frame / self.usable_frame
        if self.smear_start is not None and self.smear_start <= frame < self.smear_start + self.smear_frames:
            return 0.75
        return 0.0


@dataclass(frozen=True)
class LoggedEvent:
    event_type: EventType
    frame_index: int
    end_frame_index: int | None = None
    recovery_kind: RecoveryKind | None = None
    termination: Termination | None = None


@dataclass
class ScriptedTeleoperator:
    anatomy: Anatomy
    plan: EpisodePlan
    params: TeleopParams
    max_frames: int
    phase: Phase = Phase.PRE_USABLE
    events: list[LoggedEvent] = field(default_factory=list)
    _held: MotionAction = MotionAction.FORWARD
    _phase_start: int = 0
    _recovery: tuple[int, int, RecoveryKind] | None = None
    _inspected: set[int] = field(default_factory=set)
    _inspect_target: int = 0
    _inspect_decisions: int = 0
    _aligned: int = 0

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def _enter(self, phase: Phase, frame: int) -> None:
        self.phase, self._phase_start = phase, frame

    def _emit(self, event: EventType, frame: int, **extra) -> None:
        self.events.append(LoggedEvent(event, frame, **extra))

    def _terminate(self, frame: int, outcome: Termination) -> None:
        self._emit(EventType.TERMINATION, frame, termination=outcome)
        self._enter(Phase.STOPPING, frame)

    def _target(self, ids: np.ndarray, order: tuple[int, ...]) -> tuple[float, float] | None:
        for instance in order:
            ys, xs = np.nonzero(ids == instance)
            if xs.size >= MIN_TARGET_PX:
                h, w = ids.shape
                return float(xs.mean() - (w - 1) / 2), float(ys.mean() - (h - 1) / 2)
        return None

    def act(self, obs: SimulatorView) -> MotionAction:
        """The command for this frame; events are logged as their conditions occur."""
        f, s = obs.frame_index, obs.state.s_mm
        st = self.anatomy.stenosis
        ids = obs.render.instances
        haze = self.plan.haze(f)
        if self.phase is Phase.PRE_USABLE:
            if f < self.plan.usable_frame:
                return MotionAction.FORWARD
            self._emit(EventType.USABLE_VIEW, f)
            self._enter(Phase.EXPLORE, f)
        if self.phase is Phase.STOPPING:
            if f - self._phase_start + 1 >= self.params.stop_frames:
                self._enter(Phase.DONE, f)
            return MotionAction.STOP
        past_entry = self.phase in (Phase.TRAVERSE, Phase.DISTAL, Phase.RETURN, Phase.ABORT)
        if f >= self.max_frames - self.params.stop_frames - 1 and self.phase is not Phase.ABORT:
            if not past_entry:
                raise EpisodeFailed(f"stenosis entry not reached in {self.max_frames} frames")
            if self.phase in (Phase.TRAVERSE, Phase.DISTAL):
                self._emit(EventType.RECONSTRUCTION_STOP, f)
            self._terminate(f, Termination.INCOMPLETE)
            return MotionAction.STOP

        # Recovery: withdraw while the view is smeared or the wall is too close.
        if self._recovery is not None:
            start, until, kind = self._recovery
            if f <= until or (kind is RecoveryKind.POOR_VISIBILITY and haze > 0):
                if kind is RecoveryKind.POOR_VISIBILITY and haze > 0:
                    self._recovery = (start, f + 3, kind)
                return MotionAction.BACKWARD
            self._emit(EventType.RECOVERY, start, end_frame_index=f - 1, recovery_kind=kind)
            self._recovery = None
        in_open_lumen = self.phase in (Phase.EXPLORE, Phase.INSPECT, Phase.ALIGN)
        if in_open_lumen and haze > 0:
            self._recovery = (f, f + 3, RecoveryKind.POOR_VISIBILITY)
            return MotionAction.BACKWARD
        if in_open_lumen and wall_too_close(obs.wall_clearance_mm, self.params):
            self._recovery = (f, f + WALL_RECOVERY_FRAMES - 1, RecoveryKind.WALL_PROXIMITY)
            return MotionAction.BACKWARD

        self._advance_phase(obs, f, s, st, ids)
        if self.phase is Phase.STOPPING:
            return MotionAction.STOP
        if self.phase is Phase.ABORT:
            if f - self._phase_start >= ABORT_BACKWARD_FRAMES:
                self._terminate(f, Termination.INCOMPLETE)
                return MotionAction.STOP
            return MotionAction.BACKWARD
        if (f - self.plan.usable_frame) % self.params.hold_frames == 0:
            self._held = self._decide(ids)
        return self._held

    def _advance_phase(self, obs: SimulatorView, f: int, s: float, st, ids: np.ndarray) -> None:
        if self.phase in (Phase.EXPLORE, Phase.INSPECT):
            if stenosis_confirmed(ids, s, st, self.params):
                self._emit(EventType.STENOSIS_CONFIRMATION, f)
                self._enter(Phase.ALIGN, f)
                self._aligned = 0
            elif self.phase is Phase.EXPLORE and self.plan.inspect:
                lesions = [i for i in np.unique(ids) if i >= FIRST_POLYP and i not in self._inspected]
                for lesion in lesions:
                    if np.count_nonzero(ids == lesion) >= INSPECT_MIN_FRACTION * ids.size:
                        self._inspected.add(int(lesion))
                        self._inspect_target, self._inspect_decisions = int(lesion), 0
                        self._enter(Phase.INSPECT, f)
                        break
        elif self.phase is Phase.ALIGN:
            if ready_for_entry(self._aligned, s, st, self.params):
                self._emit(EventType.RECONSTRUCTION_START, f)
                self._enter(Phase.PREPARE, f)
        elif self.phase is Phase.PREPARE:
            if entered(s, st):
                self._emit(EventType.STENOSIS_ENTRY, f)
                self._enter(Phase.TRAVERSE, f)
        elif self.phase is Phase.TRAVERSE:
            if self.plan.incomplete and f - self._phase_start >= self.plan.abort_after_frames:
                self._emit(EventType.RECONSTRUCTION_STOP, f)
                self._enter(Phase.ABORT, f)
            elif past_stenosis(s, st):
                if self.plan.distal_confirmation:
                    self._emit(EventType.DISTAL_END_CONFIRMATION, f)
                    self._enter(Phase.DISTAL, f)
                else:
                    self._emit(EventType.RECONSTRUCTION_STOP, f)
                    self._enter(Phase.RETURN, f)
        elif self.phase is Phase.DISTAL:
            if f - self._phase_start >= DISTAL_TO_STOP_FRAMES:
                self._emit(EventType.RECONSTRUCTION_STOP, f)
                self._enter(Phase.RETURN, f)
        elif self.phase is Phase.RETURN:
            if f - self._phase_start >= self.params.settle_frames:
                self._terminate(f, Termination.COMPLETE)

    def _decide(self, ids: np.ndarray) -> MotionAction:
        tau = self.params.tau_px
        if self.phase is Phase.INSPECT:
            target = self._target(ids, (self._inspect_target,))
            self._inspect_decisions += 1
            action = motion_action(*target, tau) if target else MotionAction.FORWARD
            if target is None or action is MotionAction.FORWARD or self._inspect_decisions >= INSPECT_DECISIONS:
                self._enter(Phase.EXPLORE, self._phase_start)
            return action
        order = (STENOSIS, LUMEN) if self.phase in (Phase.ALIGN, Phase.PREPARE, Phase.TRAVERSE) else (LUMEN, STENOSIS)
        target = self._target(ids, order)
        action = motion_action(*target, tau) if target else MotionAction.FORWARD
        if self.phase is Phase.ALIGN:
            self._aligned = self._aligned + 1 if action is MotionAction.FORWARD else 0
        return action
