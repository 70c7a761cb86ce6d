"""What every importer of reviewed annotations produces, and how bad elements are reported.

Importers (CVAT, COCO, Label Studio) turn a tool's export into ``ReviewedInstance``s and
collect an ``ImportProblem`` per element they cannot take. Strict mode raises
``ImportFailed`` listing every problem; lenient mode quarantines the bad elements into a
report and keeps every valid one. A file that cannot be read at all raises ``ImportFailed``
in both modes (the review-import stage quarantines it in lenient mode).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import EndoCausalError
from schemas.vocab import EventType, InstanceClass, OpeningShape, RecoveryKind, Termination


@dataclass(frozen=True)
class ReviewedInstance:
    """One reviewed instance on one frame, as a tool exported it."""

    recording_id: str
    frame_index: int
    instance_class: InstanceClass
    polygon: np.ndarray  # (k, 2) pixel x, y; k >= 3, valid (repaired if it was not)
    source: str  # tool and format, e.g. "cvat-video-1.1"
    element: str  # where it came from in the file, for messages
    track_id: int | None = None
    reviewer: str | None = None
    review_time: datetime | None = None
    opening_shape: OpeningShape | None = None
    proposal_id: str | None = None  # the proposal it corrects, when the tool kept the link
    needs_review: bool = False
    deleted: bool = False  # the reviewer rejected the linked proposal


@dataclass(frozen=True)
class ReviewedEvent:
    """One episode event as an annotator marked it (recovery: an inclusive frame interval)."""

    recording_id: str
    event_type: EventType
    frame_index: int
    source: str
    element: str
    end_frame_index: int | None = None
    recovery_kind: RecoveryKind | None = None
    termination: Termination | None = None


@dataclass(frozen=True)
class ImportProblem:
    """One element a file could not contribute (or had repaired), and why."""

    file: str
    element: str  # e.g. "track 3 <polygon> frame 12"
    reason: str
    frame_index: int | None = None
    repaired: bool = False  # kept after repair (e.g. make_valid); reported, not dropped

    def __str__(self) -> str:
        frame = f" frame {self.frame_index}" if self.frame_index is not None else ""
        verb = "repaired" if self.repaired else "rejected"
        return f"{self.file}:{frame} {self.element}: {verb}: {self.reason}"


@dataclass
class ImportResult:
    instances: list[ReviewedInstance] = field(default_factory=list)
    events: list[ReviewedEvent] = field(default_factory=list)
    problems: list[ImportProblem] = field(default_factory=list)
    # (recording, frame) pairs the reviewer saw; None: every frame of the recording (a
    # video task). Proposals on frames nobody reviewed are neither accepted nor deleted.
    reviewed_frames: set[tuple[str, int]] | None = None

    @property
    def rejected(self) -> list[ImportProblem]:
        return [p for p in self.problems if not p.repaired]


class ImportFailed(EndoCausalError, ValueError):
    """A reviewed file has elements that cannot be imported (strict mode), or cannot be read at all."""

    def __init__(self, problems: list[ImportProblem]):
        self.problems = problems
        super().__init__(f"{len(problems)} element(s) cannot be imported:\n" + "\n".join(map(str, problems)))


def read_json(path: str | Path) -> Any:
    """The JSON document of a reviewed file; ``ImportFailed`` naming the file when it cannot be
    read or parsed (missing, not UTF-8, not JSON, truncated, nested too deep)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ImportFailed([ImportProblem(str(path), "file", f"cannot be read: {exc}")]) from exc
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ImportFailed([ImportProblem(str(path), "JSON document", f"malformed JSON: {exc}")]) from exc
