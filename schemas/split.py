"""Records of the split stage (SPEC §3.14): one split per recording, carried by every decision."""

from __future__ import annotations

from typing import ClassVar

from schemas.records import Decision, Identifier, Record
from schemas.vocab import Organ, Split


class SplitAssignment(Record):
    """The split of one original recording; its every frame and derived variant share it."""

    SCHEMA_NAME: ClassVar[str] = "SplitAssignment"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id",)

    recording_id: Identifier
    organ: Organ
    split: Split


class SplitDecision(Decision):
    """A ``Decision`` with the split of its recording: every Decision field and rule, plus ``split``."""

    SCHEMA_NAME: ClassVar[str] = "SplitDecision"

    split: Split
