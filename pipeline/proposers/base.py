"""What every mask proposer gives the propose stage."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from schemas.vocab import InstanceClass, ProposerBackend


@dataclass(frozen=True)
class MaskProposal:
    """One proposed instance on one frame; ``track_id`` is stable across the recording."""

    frame_index: int
    track_id: int
    instance_class: InstanceClass
    mask: np.ndarray  # bool (H, W)
    score: float  # in [0, 1]
    prompt: str | None = None


class Proposer(Protocol):
    """A proposer runs over one recording's frames and yields its proposals in frame order."""

    backend: ProposerBackend
    model_id: str
    checkpoint_sha256: str | None

    def propose(self, frames: Iterable[np.ndarray], n_frames: int) -> Iterator[MaskProposal]:
        """Proposals for RGB uint8 frames (H, W, 3), streamed in order."""
        ...
