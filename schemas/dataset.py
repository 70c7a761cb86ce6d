"""Records of the assembled dataset (data/endocausal): where each stored frame lives, and its tables."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import Field

from schemas.augment import AugmentVariant
from schemas.pointmaps import PointMapIndex
from schemas.records import (
    Episode,
    Event,
    ExcludedRecording,
    FrameIndex,
    FrameRecord,
    Hull,
    Identifier,
    InstanceAnnotation,
    ManifestEntry,
    Proposal,
    Record,
    RecordingMetadata,
)
from schemas.split import SplitAssignment, SplitDecision


class FrameLocation(Record):
    """One decoded frame of an original recording: row ``row`` of the uint8 (n, H, W, 3) array ``file``."""

    SCHEMA_NAME: ClassVar[str] = "FrameLocation"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index")

    recording_id: Identifier
    frame_index: FrameIndex
    file: Annotated[str, Field(pattern=r"^frames/[A-Za-z0-9_.-]+\.npy$", description="relative to the dataset root")]
    row: Annotated[int, Field(ge=0)]


DATASET_TABLES: dict[str, type[Record]] = {
    "decisions": SplitDecision,  # original (with their split) and augmented (train) decisions
    "episodes": Episode,
    "recordings": RecordingMetadata,  # ingest: the raw metadata.json of each recording
    "manifest": ManifestEntry,  # ingest: sha256 of every raw file, paths relative to the raw root
    "frames": FrameRecord,  # ingest: the per-frame teleoperation command log
    "proposals": Proposal,  # the machine proposals the review corrected
    "instances": InstanceAnnotation,  # the reviewed instances, linked to their proposals
    "events": Event,
    "hulls": Hull,
    "split_assignments": SplitAssignment,
    "augment_variants": AugmentVariant,
    "pointmap_index": PointMapIndex,
    "frames_index": FrameLocation,
    "excluded_recordings": ExcludedRecording,  # ingested, not in the dataset: the review read none of it
}
"""Every table of ``data/endocausal/tables/<name>.parquet`` with its record model."""
