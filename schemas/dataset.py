"""Records of the assembled dataset (data/endocausal): where each stored frame lives."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field

from schemas.records import FrameIndex, Identifier, Record


class FrameLocation(Record):
    """One decoded frame of an original recording: row ``row`` of the uint8 (n, H, W, 3) array ``file``."""

    SCHEMA_NAME: ClassVar[str] = "FrameLocation"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index")

    recording_id: Identifier
    frame_index: FrameIndex
    file: Annotated[str, Field(pattern=r"^frames/[A-Za-z0-9_.-]+\.npy$", description="relative to the dataset root")]
    row: Annotated[int, Field(ge=0)]
