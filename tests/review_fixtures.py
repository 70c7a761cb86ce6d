"""Small real inputs for the review tests: recordings' metadata, proposals from masks, and
other tools' real files broken the ways files break."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from annotator.review import ImportFailed
from pipeline.proposers.base import MaskProposal
from pipeline.proposers.proposals import proposal_record
from schemas.records import Intrinsics, Proposal, RecordingMetadata, RecordingSource
from schemas.vocab import InstanceClass, Organ, ProposerBackend

WIDTH, HEIGHT, FRAMES = 64, 48, 10


def metadata(recording_id: str = "rec-a") -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=recording_id,
        organ=Organ.COLON,
        fps=20,
        width=WIDTH,
        height=HEIGHT,
        frame_count=FRAMES,
        intrinsics=Intrinsics(fx=40, fy=40, cx=32, cy=24),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
    )


def box_mask(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[y0:y1, x0:x1] = True
    return mask


def proposal(
    mask: np.ndarray,
    frame: int,
    track: int,
    cls: InstanceClass = InstanceClass.POLYP,
    recording_id: str = "rec-a",
    score: float = 0.8,
) -> Proposal:
    """A stored classical proposal of ``mask``, through the propose stage's own encoder."""
    return proposal_record(
        recording_id, MaskProposal(frame, track, cls, mask, score), ProposerBackend.CLASSICAL, "test", "0" * 8
    )


def broken_copy(real: Path, breaks: Callable[[bytes], bytes], path: Path) -> Path:
    """``path`` holding the bytes of the real file ``real`` as ``breaks`` breaks them (skips without ``real``)."""
    if not real.exists():
        pytest.skip(f"{real} is not present")
    path.write_bytes(breaks(real.read_bytes()))
    return path


def assert_unreadable(read: Callable[[Path], object], path: Path, says: str) -> None:
    """``read(path)`` fails with one problem, naming ``path``, whose reason starts with ``says``."""
    with pytest.raises(ImportFailed) as failed:
        read(path)
    [problem] = failed.value.problems
    assert problem.file == str(path) and problem.reason.startswith(says), str(problem)
