"""The closed-loop runtime, one implementation for the simulator and the robot (SPEC §4).

Frame by frame, a :class:`Camera` gives an image and an :class:`Actuator` executes one
frame of the current motor command. Every ``stride``-th frame (0, 4, 8, ... of the 20 fps
camera) is a decision: the motors hold, the geometry worker's completed results are taken
in, the policy sees an :class:`~pipeline.runtime.policy.Observation` (current and past decision
frames, the instruction, the executed reconstruction state, completed geometry) and answers
with text that :func:`~pipeline.rules.output_format.parse_output` reads. Then:

- the motion action becomes the canonical motor command for the next ``stride`` frames; a
  missing or malformed one holds the motors (``stop``), and is logged;
- the executed reconstruction state follows the *parsed navigation state*
  (:func:`~pipeline.rules.reconstruction.executed_state`), never the predicted command; OFF to
  ON opens the geometry worker's active interval, ON to OFF closes it;
- the worker may get a new request (its own submission policy);
- the episode ends on ``stop`` with the navigation state ``completed`` (back in the normal
  lumen) or ``terminated``, after ``max_invalid_outputs`` malformed outputs in a row, or at
  ``max_decisions``.

Any error (a lost frame, a motor-driver fault, a policy crash) triggers the actuator's
emergency stop before it propagates; pending geometry work is cancelled at episode end. The
report is the last decision's memory heads at 0.5 and the last valid opening shape
(:meth:`pipeline.rules.report.EpisodeReport.predicted`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from pipeline.config import Params
from pipeline.rules.motor_command import MotorCommand, motor_command
from pipeline.rules.output_format import parse_output
from pipeline.rules.reconstruction import executed_state
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.geometry_worker import GeometryWorker
from pipeline.runtime.lockstep import Episode, lockstep, one_at_a_time
from pipeline.runtime.policy import Observation, Policy, PolicyDecision
from schemas.errors import EndoCausalError
from schemas.vocab import (
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    ReconstructionState,
)

HOLD = motor_command(MotionAction.STOP)


class FrameLost(EndoCausalError, RuntimeError):
    """The camera gave no new frame in time."""


class Camera(Protocol):
    def read(self) -> np.ndarray:
        """The next RGB uint8 (H, W, 3) frame; raises :class:`FrameLost` when none comes."""
        ...


class Actuator(Protocol):
    def execute(self, command: MotorCommand) -> None:
        """Drive ``command`` for one camera frame."""
        ...

    def hold(self) -> None:
        """Stop the motors while the policy decides (in simulation no time passes then)."""
        ...

    def emergency_stop(self, reason: str) -> None:
        """Stop everything now, whatever state the device is in; never raises."""
        ...


class EpisodeEnd(StrEnum):
    COMPLETED = "completed"  # stop after the policy reported the normal lumen
    TERMINATED = "terminated"  # stop with the policy's incomplete termination
    INVALID_OUTPUT = "invalid_output"  # max_invalid_outputs malformed outputs in a row
    MAX_DECISIONS = "max_decisions"  # the decision budget ran out


@dataclass(frozen=True)
class LoopSettings:
    stride: int  # a decision every stride-th frame
    history: int  # previous decision frames per observation
    max_decisions: int
    max_invalid_outputs: int
    instruction: str

    @classmethod
    def from_params(cls, params: Params) -> "LoopSettings":
        r = params.runtime
        return cls(
            params.labels.stride,
            r.history,
            r.max_decisions,
            r.max_invalid_outputs,
            params.assemble.instruction,
        )


@dataclass(frozen=True)
class DecisionRecord:
    """One decision as the loop saw and executed it."""

    step: int
    frame_index: int
    text: str
    problems: tuple[str, ...]  # parse problems; empty for a valid output
    reasoning: str | None
    navigation_state: NavigationState | None
    motion_action: MotionAction | None  # as parsed
    executed_action: MotionAction  # what the motors did (stop when the parsed one is missing)
    opening_shape: OpeningShape | None
    reconstruction_action: ReconstructionAction | None
    reconstruction_state: ReconstructionState  # executed, after this decision
    geometry_available: bool  # in the observation
    geometry_submitted: bool  # a geometry request went out after this decision
    report_probabilities: dict[LesionClass, float]
    policy_seconds: float

    def as_dict(self) -> dict[str, object]:
        return {
            "step": self.step,
            "frame_index": self.frame_index,
            "text": self.text,
            "problems": list(self.problems),
            "navigation_state": self.navigation_state.value if self.navigation_state else None,
            "motion_action": self.motion_action.value if self.motion_action else None,
            "executed_action": self.executed_action.value,
            "opening_shape": self.opening_shape.value if self.opening_shape else None,
            "reconstruction_action": self.reconstruction_action.value if self.reconstruction_action else None,
            "reconstruction_state": self.reconstruction_state.value,
            "geometry_available": self.geometry_available,
            "geometry_submitted": self.geometry_submitted,
            "report_probabilities": {str(c): p for c, p in self.report_probabilities.items()},
            "policy_seconds": round(self.policy_seconds, 6),
        }


@dataclass(frozen=True)
class EpisodeResult:
    decisions: list[DecisionRecord]
    frames: int  # camera frames read
    end: EpisodeEnd
    report: EpisodeReport
    geometry_requests: list[tuple[int, tuple[int, ...]]]  # (step, frames) of each request
    geometry_seconds: list[float]  # estimator time of each request used


FrameCallback = Callable[[int, np.ndarray, DecisionRecord | None], None]


def run_episode(
    camera: Camera,
    actuator: Actuator,
    policy: Policy,
    worker: GeometryWorker,
    settings: LoopSettings,
    on_frame: FrameCallback | None = None,
) -> EpisodeResult:
    """Drive one episode to its end (see the module doc); ``on_frame`` sees every frame with
    the latest decision (a video or a live view)."""
    policy.reset()
    return lockstep({0: episode(camera, actuator, worker, settings, on_frame)}, one_at_a_time(policy.decide))[0]


def episode(
    camera: Camera,
    actuator: Actuator,
    worker: GeometryWorker,
    settings: LoopSettings,
    on_frame: FrameCallback | None = None,
) -> Episode[EpisodeResult]:
    """The episode of :func:`run_episode` as a lockstep episode (pipeline/runtime/lockstep.py): it
    yields each decision's observation and is sent the policy's answer and its seconds."""
    state = ReconstructionState.OFF
    decisions: list[DecisionRecord] = []
    history: deque[np.ndarray] = deque(maxlen=settings.history)
    command, invalid_run, frame, end = HOLD, 0, 0, None
    try:
        while end is None:
            image = camera.read()
            worker.offer(frame, image)
            if frame % settings.stride == 0:
                if len(decisions) == settings.max_decisions:
                    end = EpisodeEnd.MAX_DECISIONS
                    break
                actuator.hold()
                step = frame // settings.stride + 1
                worker.poll(step)
                clip = worker.clip()
                observation = Observation(
                    step, frame, image, tuple(history), settings.instruction, state, clip is not None, clip
                )
                decision, seconds = yield observation
                record = _record(decision, seconds, observation, worker)
                decisions.append(record)
                history.append(image)
                state = record.reconstruction_state
                command = motor_command(record.executed_action)
                invalid_run = invalid_run + 1 if record.problems else 0
                end = _end(record, invalid_run, settings)
            if on_frame is not None:
                on_frame(frame, image, decisions[-1] if decisions else None)
            frame += 1
            if end is None:
                actuator.execute(command)
        actuator.hold()
    except BaseException as exc:
        actuator.emergency_stop(f"{type(exc).__name__}: {exc}")
        raise
    finally:
        worker.close()
    report = EpisodeReport.predicted(decisions[-1].report_probabilities, (d.opening_shape for d in decisions))
    return EpisodeResult(decisions, frame, end, report, list(worker.requests), list(worker.seconds))


def _record(
    decision: PolicyDecision, seconds: float, observation: Observation, worker: GeometryWorker
) -> DecisionRecord:
    """The policy's answer parsed and executed: the reconstruction state follows the parsed
    navigation state (opening or closing the worker's interval), the worker may get a request."""
    frame, state = observation.frame_index, observation.reconstruction_state
    parsed = parse_output(decision.text)
    new_state = executed_state(state, parsed.navigation_state) if parsed.navigation_state else state
    if new_state is not state:
        if new_state is ReconstructionState.ON:
            worker.begin_interval(frame)
            worker.offer(frame, observation.image)
        else:
            worker.end_interval()
    submitted = worker.maybe_submit(observation.step, frame)
    return DecisionRecord(
        step=observation.step,
        frame_index=frame,
        text=decision.text,
        problems=parsed.problems,
        reasoning=parsed.reasoning,
        navigation_state=parsed.navigation_state,
        motion_action=parsed.motion_action,
        executed_action=parsed.motion_action or MotionAction.STOP,
        opening_shape=parsed.opening_shape,
        reconstruction_action=parsed.reconstruction_action,
        reconstruction_state=new_state,
        geometry_available=observation.geometry_available,
        geometry_submitted=submitted,
        report_probabilities=dict(decision.report_probabilities),
        policy_seconds=seconds,
    )


def _end(record: DecisionRecord, invalid_run: int, settings: LoopSettings) -> EpisodeEnd | None:
    if record.motion_action is MotionAction.STOP and record.navigation_state is NavigationState.COMPLETED:
        return EpisodeEnd.COMPLETED
    if record.motion_action is MotionAction.STOP and record.navigation_state is NavigationState.TERMINATED:
        return EpisodeEnd.TERMINATED
    if invalid_run >= settings.max_invalid_outputs:
        return EpisodeEnd.INVALID_OUTPUT
    return None
