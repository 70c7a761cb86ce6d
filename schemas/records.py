"""Pydantic records for every row that crosses a stage boundary (one model per table).

Each model names its contract (``SCHEMA_NAME``, ``SCHEMA_VERSION``) and the columns its
table is sorted by (``SORT_KEY``). Vocabulary fields use the enums of ``schemas.vocab``;
cross-field rules are model validators, so every reader and writer enforces them.
"""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from pathlib import PurePosixPath
from typing import Annotated, ClassVar, Self

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, FiniteFloat, model_validator

from schemas.vocab import (
    ActionSource,
    EventType,
    InstanceClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    Organ,
    ProposerBackend,
    ReconstructionAction,
    ReconstructionState,
    RecoveryKind,
    ReviewStatus,
    SafetyConstraint,
    TargetSource,
    Termination,
)

SCHEMA_VERSION = "1.1.0"


class RecordingSource(StrEnum):
    """Where a recording was made."""

    SIMULATED = "simulated"
    LAB = "lab"


class RawFileKind(StrEnum):
    """The three files of a raw recording directory."""

    VIDEO = "video"
    COMMANDS = "commands"
    METADATA = "metadata"


def _utc(value: datetime) -> datetime:
    if value.tzinfo is None:
        raise ValueError("datetime must carry a time zone (UTC)")
    return value.astimezone(UTC)


def _relative_posix(value: str) -> str:
    path = PurePosixPath(value)
    if "\\" in value or path.is_absolute() or ".." in path.parts or str(path) != value:
        raise ValueError("must be a normalised relative posix path")
    return value


Identifier = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
NonEmpty = Annotated[str, Field(min_length=1)]
FrameIndex = Annotated[int, Field(ge=0, description="0-based frame index")]
MotorLevel = Annotated[int, Field(ge=-1, le=1, description="motor command in {-1, 0, 1}")]
Pixels = Annotated[FiniteFloat, Field(description="pixels")]
PositiveInt = Annotated[int, Field(gt=0)]
UtcDatetime = Annotated[datetime, AfterValidator(_utc)]
Point = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2, description="[x, y] pixels")]


class Record(BaseModel):
    """Base of every record: unknown fields are an error."""

    model_config = ConfigDict(extra="forbid")

    SCHEMA_NAME: ClassVar[str]
    SCHEMA_VERSION: ClassVar[str] = SCHEMA_VERSION
    SORT_KEY: ClassVar[tuple[str, ...]] = ()


class Intrinsics(Record):
    """Pinhole camera intrinsics, in pixels."""

    SCHEMA_NAME: ClassVar[str] = "Intrinsics"

    fx: Pixels
    fy: Pixels
    cx: Pixels
    cy: Pixels


class RecordingMetadata(Record):
    """The raw ``metadata.json`` of one recording."""

    SCHEMA_NAME: ClassVar[str] = "RecordingMetadata"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id",)

    recording_id: Identifier
    organ: Organ
    fps: PositiveInt
    width: PositiveInt
    height: PositiveInt
    frame_count: PositiveInt
    intrinsics: Intrinsics
    source: RecordingSource
    device: NonEmpty = Field(description="e.g. phantom-simulator")
    generator: str | None = Field(None, description="software and seed of a simulated recording")


class ManifestEntry(Record):
    """One raw file with its checksum."""

    SCHEMA_NAME: ClassVar[str] = "ManifestEntry"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "path")

    recording_id: Identifier
    path: Annotated[str, AfterValidator(_relative_posix)] = Field(description="relative to the raw root")
    kind: RawFileKind
    size_bytes: Annotated[int, Field(ge=0)]
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class FrameRecord(Record):
    """One row of a recording's per-frame teleoperation command log."""

    SCHEMA_NAME: ClassVar[str] = "FrameRecord"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index")

    recording_id: Identifier
    frame_index: FrameIndex
    timestamp_s: FiniteFloat
    action: MotionAction
    motor_yaw: MotorLevel
    motor_pitch: MotorLevel
    motor_axial_a: MotorLevel
    motor_axial_b: MotorLevel


class InstanceAnnotation(Record):
    """One reviewed instance polygon on one frame."""

    SCHEMA_NAME: ClassVar[str] = "InstanceAnnotation"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index", "track_id", "annotation_id")

    annotation_id: NonEmpty
    recording_id: Identifier
    frame_index: FrameIndex
    instance_class: InstanceClass
    track_id: int
    polygon: Annotated[list[Point], Field(min_length=3)]
    opening_shape: OpeningShape | None = Field(None, description="stenosis only, one of the five classes")
    source: NonEmpty = Field(description="tool/format it came from, e.g. cvat-video-1.1")
    reviewer: str | None = None
    review_time: UtcDatetime | None = None
    review_status: ReviewStatus | None = None
    proposal_id: str | None = None
    iou_to_proposal: Annotated[float, Field(ge=0, le=1)] | None = None
    needs_review: bool = False

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.opening_shape is not None:
            if self.instance_class is not InstanceClass.STENOSIS:
                raise ValueError("opening_shape is only set on stenosis instances")
            if self.opening_shape is OpeningShape.NOT_OBSERVABLE:
                raise ValueError("opening_shape of an annotation must be one of the five classes")
        if self.review_status is ReviewStatus.ADDED and self.proposal_id is not None:
            raise ValueError("review_status 'added' has no proposal_id")
        if self.review_status in (ReviewStatus.ACCEPTED, ReviewStatus.EDITED, ReviewStatus.DELETED) and (
            self.proposal_id is None
        ):
            raise ValueError(f"review_status '{self.review_status}' requires proposal_id")
        if self.iou_to_proposal is not None and self.proposal_id is None:
            raise ValueError("iou_to_proposal requires proposal_id")
        return self


class Proposal(Record):
    """One machine-proposed instance mask on one frame, with the provenance of its model."""

    SCHEMA_NAME: ClassVar[str] = "Proposal"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index", "track_id", "proposal_id")

    proposal_id: NonEmpty = Field(description="unique: recording, backend, track and frame")
    recording_id: Identifier
    frame_index: FrameIndex
    track_id: Annotated[int, Field(ge=0)]
    instance_class: InstanceClass
    mask_rle: NonEmpty = Field(description="COCO compressed RLE counts (pycocotools), column-major")
    mask_height: PositiveInt
    mask_width: PositiveInt
    bbox: Annotated[list[FiniteFloat], Field(min_length=4, max_length=4, description="x, y, w, h pixels")]
    area: Annotated[int, Field(gt=0, description="mask pixels")]
    score: Annotated[float, Field(ge=0, le=1)]
    backend: ProposerBackend
    model_id: NonEmpty = Field(description="checkpoint name or algorithm name and version")
    checkpoint_sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")] | None = Field(
        None, description="sha256 over the checkpoint directory's files; None for the classical backend"
    )
    prompt: str | None = Field(None, description="text prompt (sam3)")
    params_hash: NonEmpty = Field(description="sha256 of the proposer's parameters")


class Event(Record):
    """One timeline event; recovery events are inclusive frame intervals."""

    SCHEMA_NAME: ClassVar[str] = "Event"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index", "event_type", "event_id")

    event_id: NonEmpty
    recording_id: Identifier
    event_type: EventType
    frame_index: FrameIndex
    end_frame_index: FrameIndex | None = Field(None, description="recovery only, inclusive")
    recovery_kind: RecoveryKind | None = Field(None, description="required iff event_type is recovery")
    termination: Termination | None = Field(None, description="required iff event_type is termination")
    source: NonEmpty

    @model_validator(mode="after")
    def _check(self) -> Self:
        recovery = self.event_type is EventType.RECOVERY
        if recovery != (self.recovery_kind is not None):
            raise ValueError("recovery_kind is required for recovery events and only for them")
        if recovery != (self.end_frame_index is not None):
            raise ValueError("end_frame_index is required for recovery events and only for them")
        if self.end_frame_index is not None and self.end_frame_index < self.frame_index:
            raise ValueError("end_frame_index must be >= frame_index")
        if (self.event_type is EventType.TERMINATION) != (self.termination is not None):
            raise ValueError("termination is required for termination events and only for them")
        return self


class Decision(Record):
    """One decision step (or transition sample): the dataset's main table."""

    SCHEMA_NAME: ClassVar[str] = "Decision"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("episode_id", "frame_index", "is_transition")

    episode_id: Identifier
    recording_id: Identifier
    variant: NonEmpty = Field(description="'original' for unaugmented data")
    step: Annotated[int, Field(ge=1)]
    frame_index: FrameIndex
    is_transition: bool
    image_width: PositiveInt
    image_height: PositiveInt
    target_source: TargetSource
    target_cx: Pixels | None = None
    target_cy: Pixels | None = None
    motion_action: MotionAction
    action_source: ActionSource = Field(description="motion_action's label source: an override, the target, teleop")
    navigation_state: NavigationState
    safety_constraint: SafetyConstraint
    reconstruction_action: ReconstructionAction
    reconstruction_state_prev: ReconstructionState
    reconstruction_state: ReconstructionState
    geometry_available: bool
    geometry_frames: list[FrameIndex] = Field(
        description="the frames whose point maps the decision uses (SPEC 3.11), in order; empty when unavailable"
    )
    opening_shape: OpeningShape
    reasoning: NonEmpty
    lesion_present_polyp: bool
    lesion_present_ulcer: bool
    lesion_present_stenosis: bool
    write_polyp: bool
    write_ulcer: bool
    write_stenosis: bool
    needs_review: bool
    rule_version: NonEmpty
    params_hash: NonEmpty
    source_annotation_ids: list[str]

    @model_validator(mode="after")
    def _check(self) -> Self:
        if (self.target_cx is None) != (self.target_cy is None):
            raise ValueError("target_cx and target_cy are set together")
        if (self.target_source is TargetSource.TELEOP) != (self.target_cx is None):
            raise ValueError("target_cx/target_cy are set for stenosis and lumen targets, not for teleop")
        for lesion in ("polyp", "ulcer", "stenosis"):
            if getattr(self, f"write_{lesion}") and not getattr(self, f"lesion_present_{lesion}"):
                raise ValueError(f"write_{lesion} requires lesion_present_{lesion}")
        if self.geometry_available == (self.opening_shape is OpeningShape.NOT_OBSERVABLE):
            raise ValueError("opening_shape is 'not observable' exactly when geometry is unavailable")
        if self.geometry_available != bool(self.geometry_frames):
            raise ValueError("geometry_frames are listed exactly when geometry is available")
        if self.geometry_frames and (
            self.geometry_frames != sorted(set(self.geometry_frames)) or self.geometry_frames[-1] > self.frame_index
        ):
            raise ValueError("geometry_frames are distinct, in order and not after the decision's frame")
        override = {MotionAction.STOP: ActionSource.TERMINATION, MotionAction.BACKWARD: ActionSource.RECOVERY}
        if self.action_source in override.values() and override.get(self.motion_action) is not self.action_source:
            raise ValueError(f"action_source {self.action_source.value} labels {self.motion_action.value}")
        if self.action_source not in override.values() and self.action_source.value != self.target_source.value:
            raise ValueError("an action from the target or teleop names that source as target_source")
        return self


class Episode(Record):
    """One episode (a recording or one augmented variant of it) with its event timeline."""

    SCHEMA_NAME: ClassVar[str] = "Episode"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("episode_id",)

    episode_id: Identifier
    recording_id: Identifier
    organ: Organ
    variant: NonEmpty
    frame_count: PositiveInt
    first_decision_frame: FrameIndex
    n_steps: Annotated[int, Field(ge=0)]
    termination: Termination
    opening_shape: OpeningShape
    report_polyp_present: bool
    report_ulcer_present: bool
    report_stenosis_present: bool
    needs_review: bool
    events: list[Event]

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.opening_shape is OpeningShape.NOT_OBSERVABLE:
            raise ValueError("an episode's opening_shape is one of the five classes")
        if self.first_decision_frame >= self.frame_count:
            raise ValueError("first_decision_frame must be < frame_count")
        for event in self.events:
            if event.recording_id != self.recording_id:
                raise ValueError(f"event {event.event_id} belongs to recording {event.recording_id}")
            if event.termination is not None and event.termination is not self.termination:
                raise ValueError(f"termination event {event.event_id} says {event.termination}")
        return self


class Hull(Record):
    """The convex hull of one reviewed (not deleted) instance polygon, with its derived geometry.

    ``hull`` is the exterior ring without the repeated closing point, counter-clockwise in
    shapely's convention (positive shoelace area in the image's x, y; y points down, so on
    screen the ring runs clockwise). ``annotation_id`` is the source InstanceAnnotation.
    """

    SCHEMA_NAME: ClassVar[str] = "Hull"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id", "frame_index", "instance_class", "annotation_id")

    annotation_id: NonEmpty
    recording_id: Identifier
    frame_index: FrameIndex
    instance_class: InstanceClass
    track_id: int
    hull: Annotated[list[Point], Field(min_length=3)]
    centroid_x: Pixels
    centroid_y: Pixels
    area: Annotated[FiniteFloat, Field(gt=0, description="px^2")]
    bbox: Annotated[list[FiniteFloat], Field(min_length=4, max_length=4, description="x, y, w, h pixels")]
    needs_review: bool
    review_status: ReviewStatus | None = None

    @model_validator(mode="after")
    def _check(self) -> Self:
        if self.review_status is ReviewStatus.DELETED:
            raise ValueError("a deleted instance has no hull")
        if self.hull[0] == self.hull[-1]:
            raise ValueError("hull must not repeat its closing point")
        ring = self.hull + self.hull[:1]
        if sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:])) <= 0:
            raise ValueError("hull must be counter-clockwise with positive area")
        if self.bbox[2] <= 0 or self.bbox[3] <= 0:
            raise ValueError("bbox width and height must be positive")
        return self


class ExcludedRecording(Record):
    """An ingested recording left out of the dataset, and why: the review import (lenient mode)
    read no review of it (its reviewed file unreadable or missing, or no submitted task of it)."""

    SCHEMA_NAME: ClassVar[str] = "ExcludedRecording"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("recording_id",)

    recording_id: Identifier
    file: str | None = Field(None, description="its reviewed file, when the format has one per recording")
    reason: NonEmpty


RECORD_MODELS: tuple[type[Record], ...] = (
    Intrinsics,
    RecordingMetadata,
    ManifestEntry,
    FrameRecord,
    InstanceAnnotation,
    Proposal,
    Event,
    Decision,
    Episode,
    Hull,
)
