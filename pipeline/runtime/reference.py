"""Reference policies for the closed-loop trials: what success looks like without looking.

Neither reads the image nor the simulator's ground truth. Both answer in the six-field format
(:func:`pipeline.rules.output_format.format_output`) with a fixed navigation state
(``explore_lumen``), safety constraint ``none``, opening shape ``not observable`` and
reconstruction command ``no_change``; the reasoning is the template's (nothing in view) for
their own motion. Their report probabilities are 0. As they never report the normal lumen, a
``stop`` does not end the episode: it runs to the decision budget (``runtime.max_decisions``).

- :class:`ForwardPolicy`: ``forward`` at every decision, ``stop`` at the last one of the budget;
- :class:`RandomPolicy`: a uniformly random one of the 11 motion actions, from a generator
  seeded by ``robot_trial.seed`` and the trial id (reset per episode), so a trial is deterministic.
"""

from __future__ import annotations

import hashlib

import numpy as np

from pipeline.config import LabelParams, Params
from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.rules.reasoning import reasoning_text
from pipeline.runtime.policy import Observation, PolicyDecision
from schemas.vocab import (
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    SafetyConstraint,
    TargetSource,
)

_MOTIONS = tuple(MotionAction)
_NO_REPORT = {c: 0.0 for c in LesionClass}


def _answer(observation: Observation, action: MotionAction, labels: LabelParams) -> PolicyDecision:
    """The fixed six fields around ``action``, with report probabilities 0."""
    height, width = observation.image.shape[:2]
    state, safety = NavigationState.EXPLORE_LUMEN, SafetyConstraint.NONE
    output = DecisionOutput(
        reasoning=reasoning_text(
            (),
            TargetSource.TELEOP,
            None,
            state,
            safety,
            action,
            width,
            height,
            labels.centre_fraction,
            labels.offset_quantum_px,
        ),
        navigation_state=state,
        safety_constraint=safety,
        opening_shape=OpeningShape.NOT_OBSERVABLE,
        motion_action=action,
        reconstruction_action=ReconstructionAction.NO_CHANGE,
    )
    return PolicyDecision(format_output(output), dict(_NO_REPORT))


class ForwardPolicy:
    """:class:`~pipeline.runtime.policy.Policy` that advances until ``runtime.max_decisions``, then stops."""

    name = "forward"

    def __init__(self, params: Params):
        self.max_decisions = params.runtime.max_decisions
        self.labels = params.labels

    def reset(self) -> None:
        """Nothing to forget."""

    def decide(self, observation: Observation) -> PolicyDecision:
        action = MotionAction.STOP if observation.step >= self.max_decisions else MotionAction.FORWARD
        return _answer(observation, action, self.labels)


def trial_seed(seed: int, trial_id: str) -> list[int]:
    """A generator seed from ``seed`` and a trial id (stable across processes, unlike ``hash``)."""
    return [seed, int.from_bytes(hashlib.sha256(trial_id.encode()).digest()[:8], "little")]


class RandomPolicy:
    """:class:`~pipeline.runtime.policy.Policy` with a uniformly random motion action at every decision."""

    name = "random"

    def __init__(self, params: Params, trial_id: str):
        self.seed = trial_seed(params.robot_trial.seed, trial_id)
        self.labels = params.labels
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def decide(self, observation: Observation) -> PolicyDecision:
        return _answer(observation, _MOTIONS[int(self._rng.integers(len(_MOTIONS)))], self.labels)
