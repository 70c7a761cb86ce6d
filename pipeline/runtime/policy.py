"""What the closed-loop runtime asks of a policy (the trained StenoVLA-3D, or the rule-based expert).

The runtime owns the camera, the executed reconstruction state and the geometry worker; a
policy sees one ``Observation`` per decision and answers with the generated text (parsed by
``pipeline.rules.output_format.parse_output``) and its memory heads' report probabilities.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from typing import Protocol, TypeVar, runtime_checkable

import numpy as np

from schemas.vocab import LesionClass, ReconstructionState


@dataclass(frozen=True)
class Observation:
    """Everything a decision may use: current and past images, never the future."""

    step: int  # 1-based decision index k
    frame_index: int  # 0-based camera frame of this decision
    image: np.ndarray  # uint8 (H, W, 3), RGB
    history: tuple[np.ndarray, ...]  # previous decision frames, oldest first (at most the policy's history)
    instruction: str
    reconstruction_state: ReconstructionState  # the executed state before this decision
    geometry_available: bool  # a completed geometry result of the active interval exists
    clip: np.ndarray | None  # float32 (4, 16, 112, 112) packed point maps when geometry_available


@dataclass(frozen=True)
class PolicyDecision:
    """The generated six-field text and the report heads after this decision's memory update."""

    text: str
    report_probabilities: dict[LesionClass, float]  # presence of polyp, ulcer, stenosis in [0, 1]


class Policy(Protocol):
    """A decision-maker the runtime can drive; ``reset`` starts a new episode (memory cleared)."""

    name: str

    def reset(self) -> None: ...

    def decide(self, observation: Observation) -> PolicyDecision: ...


K = TypeVar("K", bound=Hashable)


@runtime_checkable
class BatchPolicy(Policy, Protocol):
    """A policy that also answers several episodes' observations at once, each episode (key) with
    its own memory since the last ``reset`` (pipeline/runtime/lockstep.py)."""

    def decide_batch(self, observations: Mapping[K, Observation]) -> Mapping[K, PolicyDecision]: ...
