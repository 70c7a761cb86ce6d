"""A scripted teleoperator that drives whole episodes through the phases of SPEC §3.6.

It sees what an operator sees (the rendered frame and, standing in for their eyes, its
ground-truth masks) and drives the tip with the 11 discrete actions: explore the lumen,
optionally inspect a lesion, align with the stenosis, prepare entry, traverse, confirm
the distal end, return to the normal lumen and stop. It withdraws (``backward``) when the
view degrades or the wall comes too close, and a share of episodes is aborted after entry
(incomplete termination). It logs the episode's events as an annotator would mark them.

It steers as a person does, not as the label rule: with its own deadband (drawn per
episode, narrower or wider than tau_a), on a view a few decisions old (reaction delay),
holding a correction too long now and then (overshoot), with spurious commands (hand
noise) and lapses in which it only pushes forward while the target drifts off-centre.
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
    in_normal_lumen,
    past_stenosis,
    ready_for_entry,
    stenosis_confirmed,
    wall_too_close,
)
from pipeline.phantom.render import FIRST_POLYP, LUMEN, STENOSIS
from pipeline.phantom.simulator import SimulatorView
from pipeline.rules.action import motion_action
from schemas.vocab import STEERING_ACTIONS, EventType, MotionAction, RecoveryKind, Termination

MIN_TARGET_FRACTION = 0.0005  # a target region smaller than this share of the image is not steered at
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
    deadband: float  # the operator's centring tolerance in this episode, a fraction of the half-width
    reaction_delay: int  # decisions between what the operator sees and what it does
    single_axis: bool  # the operator corrects one axis at a time, the larger offset first
    seed: int  # the operator's per-decision choices (overshoot, hand noise, lapses)

    @classmethod
    def draw(cls, rng: np.random.Generator, sample: SampleParams, teleop: TeleopParams) -> "EpisodePlan":
        lo, hi = teleop.usable_view_frames
        smear = rng.random() < sample.recovery_probability
        delay_lo, delay_hi = teleop.reaction_delay_decisions
        return cls(
            usable_frame=int(rng.integers(lo, hi + 1)),
            incomplete=bool(rng.random() < sample.incomplete_fraction),
            abort_after_frames=int(rng.integers(8, 24)),
            inspect=bool(rng.random() < sample.inspect_probability),
            distal_confirmation=bool(rng.random() < sample.distal_confirmation_probability),
            smear_start=int(rng.integers(60, 160)) if smear else None,
            smear_frames=int(rng.integers(12, 24)),
            deadband=float(rng.uniform(*teleop.deadband)),
            reaction_delay=int(rng.integers(delay_lo, delay_hi + 1)),
            single_axis=bool(rng.random() < teleop.single_axis_probability),
            seed=int(rng.integers(2**31 - 1)),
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
    _seen: list[tuple[float, float] | None] = field(default_factory=list)  # the target at past decisions
    _lapse_left: int = 0
    _overshoot_left: int = 0
    _rng: np.random.Generator | None = None

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.plan.seed)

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
            if xs.size >= MIN_TARGET_FRACTION * ids.size:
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
            if f - self._phase_start >= self.params.settle_frames and in_normal_lumen(s, st):
                self._terminate(f, Termination.COMPLETE)  # as the trial judge asks: stop in the normal lumen

    def _decide(self, ids: np.ndarray) -> MotionAction:
        if self.phase is Phase.INSPECT:
            target = self._target(ids, (self._inspect_target,))
            self._inspect_decisions += 1
            action = motion_action(*target, self._deadband_px(ids) / 2) if target else MotionAction.FORWARD
            if target is None or action is MotionAction.FORWARD or self._inspect_decisions >= INSPECT_DECISIONS:
                self._enter(Phase.EXPLORE, self._phase_start)
            return action
        order = (STENOSIS, LUMEN) if self.phase in (Phase.ALIGN, Phase.PREPARE, Phase.TRAVERSE) else (LUMEN, STENOSIS)
        action = self._steer(self._target(ids, order), self._deadband_px(ids))
        if self.phase is Phase.ALIGN:
            self._aligned = self._aligned + 1 if action is MotionAction.FORWARD else 0
        return action

    def _deadband_px(self, ids: np.ndarray) -> float:
        return self.plan.deadband * ids.shape[1] / 2

    def _steer(self, target_now: tuple[float, float] | None, deadband_px: float) -> MotionAction:
        """The operator's command for the target it saw ``reaction_delay`` decisions ago."""
        self._seen.append(target_now)
        target = self._seen[max(0, len(self._seen) - 1 - self.plan.reaction_delay)]
        previous, p, rng = self._held, self.params, self._rng
        if self._lapse_left > 0:
            self._lapse_left -= 1
            return MotionAction.FORWARD
        if self._overshoot_left > 0:
            self._overshoot_left -= 1
            return previous
        if rng.random() < p.lapse_probability:
            self._lapse_left = int(rng.integers(p.lapse_decisions[0], p.lapse_decisions[1] + 1)) - 1
            return MotionAction.FORWARD
        if rng.random() < p.hand_noise_probability:
            return STEERING_ACTIONS[int(rng.integers(len(STEERING_ACTIONS)))]
        near_stenosis = self.phase in (Phase.ALIGN, Phase.PREPARE, Phase.TRAVERSE)
        deadband = deadband_px * (p.stenosis_deadband_factor if near_stenosis else 1.0)
        if target is None:
            action = MotionAction.FORWARD
        elif self.plan.single_axis:  # one wheel at a time: the larger offset's axis
            dx, dy = target
            action = motion_action(dx, 0.0, deadband) if abs(dx) >= abs(dy) else motion_action(0.0, dy, deadband)
        else:
            action = motion_action(*target, deadband)
        if action is MotionAction.FORWARD and previous in STEERING_ACTIONS and rng.random() < p.overshoot_probability:
            self._overshoot_left = int(rng.integers(p.overshoot_decisions[0], p.overshoot_decisions[1] + 1)) - 1
            return previous
        return action
