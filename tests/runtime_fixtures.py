"""Small stand-ins for the closed loop's tests: a scripted policy, a frame-list camera, a
recording actuator and a geometry worker on the real photometric estimator."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor

import numpy as np

from pipeline.config import PhotometricParams
from pipeline.pointmaps.photometric import PhotometricEstimator
from pipeline.rules.geometry import GeometryParams
from pipeline.rules.motor_command import MotorCommand
from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.runtime.geometry_worker import GeometryWorker
from pipeline.runtime.loop import FrameLost, LoopSettings
from pipeline.runtime.policy import Observation, PolicyDecision
from schemas.records import Intrinsics
from schemas.vocab import (
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    SafetyConstraint,
)

WIDTH, HEIGHT = 48, 40
INTRINSICS = Intrinsics(fx=30.0, fy=30.0, cx=23.5, cy=19.5)
SETTINGS = LoopSettings(stride=4, history=2, max_decisions=50, max_invalid_outputs=2, instruction="go")
N = NavigationState


def frame(index: int) -> np.ndarray:
    """A lit tube-like frame (bright rim, dark centre) that changes with ``index``."""
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    r = np.hypot(xs - WIDTH / 2, ys - HEIGHT / 2) / (WIDTH / 2)
    level = np.clip(40 + 180 * r + index % 7, 0, 250)
    return np.stack([level, level * 0.7, level * 0.6], -1).astype(np.uint8)


def output(
    nav: NavigationState,
    action: MotionAction = MotionAction.FORWARD,
    shape: OpeningShape = OpeningShape.NOT_OBSERVABLE,
    recon: ReconstructionAction = ReconstructionAction.NO_CHANGE,
) -> str:
    return format_output(
        DecisionOutput(
            "Observation: x. Interpretation: y. Decision: z.", nav, SafetyConstraint.NONE, shape, action, recon
        )
    )


class ScriptedPolicy:
    """Answers its texts in turn (the last one repeated) and records every observation."""

    name = "scripted"

    def __init__(self, texts: Sequence[str], probabilities: dict[LesionClass, float] | None = None):
        self.texts = list(texts)
        self.probabilities = probabilities or {c: 0.0 for c in LesionClass}
        self.observations: list[Observation] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1
        self.observations = []

    def decide(self, observation: Observation) -> PolicyDecision:
        self.observations.append(observation)
        text = self.texts[min(len(self.observations), len(self.texts)) - 1]
        return PolicyDecision(text, dict(self.probabilities))


class ListCamera:
    """Frames 0 .. n-1, then :class:`FrameLost`."""

    def __init__(self, n: int):
        self.n, self.i = n, 0

    def read(self) -> np.ndarray:
        if self.i >= self.n:
            raise FrameLost(f"frame {self.i} lost")
        self.i += 1
        return frame(self.i - 1)


class RecordingActuator:
    def __init__(self) -> None:
        self.executed: list[MotorCommand] = []
        self.holds = 0
        self.emergency: list[str] = []

    def execute(self, command: MotorCommand) -> None:
        self.executed.append(command)

    def hold(self) -> None:
        self.holds += 1

    def emergency_stop(self, reason: str) -> None:
        self.emergency.append(reason)


def worker(wait_decisions: int | None = 1, executor: Executor | None = None) -> GeometryWorker:
    """The real photometric estimator; 16 views at stride 2, a request every 5 decisions."""
    estimator = PhotometricEstimator(PhotometricParams(vignetting=0.0, specular_window_px=5))
    params = GeometryParams(view_stride=2, views=16, min_decisions_between=5, wait_decisions=wait_decisions or 1)
    return GeometryWorker(estimator, INTRINSICS, params, hardware_timing=wait_decisions is None, executor=executor)
