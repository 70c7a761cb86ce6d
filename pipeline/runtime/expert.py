"""The rule-based expert policy: the dataset's labelling rules applied to the simulator's ground truth.

At each decision the expert reads the phantom's true instance masks, outlines and hulls them
exactly as the annotation path does (:func:`pipeline.runtime.sim_backend.ground_truth_hulls`),
and labels the frame with the same code as the labels
stage (:func:`pipeline.core.labelling.frame_labels`: target, motion action, safety constraint,
lesion areas; :func:`pipeline.rules.reasoning.reasoning_text`). Its timeline events are the
teleoperator's ground-truth milestones (:mod:`pipeline.phantom.progress`), logged as they
happen; the navigation state comes from that timeline by rule 6, with not-yet-happened events in the far
future, and the reconstruction command is the switch of the executed state it sets (rule 8).
The report heads are 0/1: a class is present once its hull has covered
``labels.min_visible_px`` at a decision (rule 13, :func:`pipeline.rules.report.present_classes`).

It is an upper bound for a learned policy and a check of the runtime: it needs the loop's
geometry (for the opening shape) and its termination to succeed.
"""

from __future__ import annotations

import sys

from pipeline.config import Params
from pipeline.core.labelling import frame_labels
from pipeline.phantom.progress import (
    WALL_RECOVERY_FRAMES,
    entered,
    in_normal_lumen,
    past_stenosis,
    ready_for_entry,
    stenosis_confirmed,
    wall_too_close,
)
from pipeline.phantom.render import instance_table
from pipeline.phantom.simulator import SimulatorView
from pipeline.rules.opening_shape import step_opening_shape
from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.rules.reasoning import reasoning_text
from pipeline.rules.reconstruction import executed_state, reconstruction_command
from pipeline.rules.report import present_classes
from pipeline.rules.timeline import Timeline, navigation_state
from pipeline.runtime.policy import Observation, PolicyDecision
from pipeline.runtime.sim_backend import SimCamera, ground_truth_hulls
from schemas.vocab import EventType, LesionClass, MotionAction, NavigationState, RecoveryKind, Termination

_FUTURE = sys.maxsize  # the frame of an event that has not happened yet
_OPEN_LUMEN = frozenset({NavigationState.EXPLORE_LUMEN, NavigationState.ALIGN_STENOSIS})


class ExpertPolicy:
    """:class:`~pipeline.runtime.policy.Policy` that sees the simulator's ground truth through ``camera``."""

    name = "expert"

    def __init__(self, camera: SimCamera, params: Params, trial_id: str):
        self.camera, self.params, self.trial_id = camera, params, trial_id
        self.anatomy = camera.sim.anatomy
        self._table = instance_table(self.anatomy)
        self.reset()

    def reset(self) -> None:
        self.events: dict[EventType, int] = {}
        self._recovery_until = -1  # last frame of the current withdrawal
        self._aligned = 0
        self._present: frozenset[LesionClass] = frozenset()

    def decide(self, observation: Observation) -> PolicyDecision:
        truth = self.camera.current
        if truth is None or truth.frame_index != observation.frame_index:
            raise RuntimeError(
                f"expert: ground truth is of frame {truth.frame_index if truth else None}, "
                f"the decision of frame {observation.frame_index}"
            )
        frame = observation.frame_index
        recovering = frame <= self._recovery_until
        if not recovering:
            self._advance(truth, frame)
        timeline = self._timeline()
        nav = navigation_state(timeline, frame)
        if not recovering and nav in _OPEN_LUMEN and wall_too_close(truth.wall_clearance_mm, self.params.teleop):
            self._recovery_until, recovering = frame + WALL_RECOVERY_FRAMES - 1, True
        height, width = truth.render.instances.shape
        labels = self.params.labels
        fl = frame_labels(
            ground_truth_hulls(truth.render.instances, self._table, self.trial_id, frame),
            MotionAction.FORWARD,  # the expert's own command where no target is in view
            RecoveryKind.WALL_PROXIMITY if recovering else None,
            frame >= timeline.termination,
            width,
            height,
            labels,
        )
        if nav is NavigationState.ALIGN_STENOSIS:
            self._aligned = self._aligned + 1 if fl.action is MotionAction.FORWARD else 0
        self._present |= present_classes([fl.areas], labels.min_visible_px)
        output = DecisionOutput(
            reasoning=reasoning_text(
                fl.seen,
                fl.target_source,
                fl.offset,
                nav,
                fl.safety,
                fl.action,
                width,
                height,
                labels.centre_fraction,
                labels.offset_quantum_px,
            ),
            navigation_state=nav,
            safety_constraint=fl.safety,
            opening_shape=step_opening_shape(self.anatomy.stenosis.shape, observation.geometry_available),
            motion_action=fl.action,
            reconstruction_action=reconstruction_command(
                observation.reconstruction_state, executed_state(observation.reconstruction_state, nav)
            ),
        )
        return PolicyDecision(format_output(output), {c: float(c in self._present) for c in LesionClass})

    def _advance(self, truth: SimulatorView, frame: int) -> None:
        """Log the event whose ground-truth milestone this frame reaches (at most one)."""
        events, teleop = self.events, self.params.teleop
        if EventType.USABLE_VIEW not in events:
            events[EventType.USABLE_VIEW] = frame  # trials start with a clear lens
        s, stenosis = truth.state.s_mm, self.anatomy.stenosis
        nav = navigation_state(self._timeline(), frame)
        if nav is NavigationState.EXPLORE_LUMEN and stenosis_confirmed(truth.render.instances, s, stenosis, teleop):
            events[EventType.STENOSIS_CONFIRMATION] = frame
        elif nav is NavigationState.ALIGN_STENOSIS and ready_for_entry(self._aligned, s, stenosis, teleop):
            events[EventType.RECONSTRUCTION_START] = frame
        elif nav is NavigationState.PREPARE_STENOSIS_ENTRY and entered(s, stenosis):
            events[EventType.STENOSIS_ENTRY] = frame
        elif nav is NavigationState.TRAVERSE_STENOSIS and past_stenosis(s, stenosis):
            events[EventType.RECONSTRUCTION_STOP] = frame
        elif (
            nav is NavigationState.CONFIRM_STENOSIS_END
            and frame - events[EventType.RECONSTRUCTION_STOP] >= teleop.settle_frames
            and in_normal_lumen(s, stenosis)
        ):
            events[EventType.TERMINATION] = frame

    def _timeline(self) -> Timeline:
        """The timeline so far; events still to come lie in the far future."""
        at = self.events.get
        return Timeline(
            episode_id=self.trial_id,
            usable_view=self.events[EventType.USABLE_VIEW],
            stenosis_confirmation=at(EventType.STENOSIS_CONFIRMATION, _FUTURE),
            reconstruction_start=at(EventType.RECONSTRUCTION_START, _FUTURE),
            stenosis_entry=at(EventType.STENOSIS_ENTRY, _FUTURE),
            distal_end_confirmation=None,
            reconstruction_stop=at(EventType.RECONSTRUCTION_STOP, _FUTURE),
            termination=at(EventType.TERMINATION, _FUTURE),
            outcome=Termination.COMPLETE,
            recoveries=(),
        )
