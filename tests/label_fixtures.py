"""Synthetic episodes for the labelling tests: a valid timeline, box hulls, a command log."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.core.labelling import EpisodeInputs
from pipeline.rules.motor_command import motor_command
from pipeline.rules.timeline import ORDER
from schemas.records import Event, FrameRecord, Hull, InstanceAnnotation, Intrinsics, RecordingMetadata, RecordingSource
from schemas.vocab import EventType, InstanceClass, MotionAction, OpeningShape, Organ, RecoveryKind, Termination

REC = "rec-l"


@dataclass(frozen=True)
class Box:
    """An axis-aligned hull with integer corners (its centroid is exact in floating point)."""

    frame: int
    cls: InstanceClass
    x0: int
    y0: int
    x1: int
    y1: int
    needs_review: bool = False


def metadata(frames: int, width: int = 320, height: int = 256) -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=REC,
        organ=Organ.COLON,
        fps=20,
        width=width,
        height=height,
        frame_count=frames,
        intrinsics=Intrinsics(fx=100, fy=100, cx=width / 2, cy=height / 2),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
    )


def event(kind: EventType, frame: int, end: int | None = None, **extra) -> Event:
    return Event(
        event_id=f"{REC}/{kind.value}/{frame}",
        recording_id=REC,
        event_type=kind,
        frame_index=frame,
        end_frame_index=end,
        source="test",
        **extra,
    )


def timeline_events(
    frames: list[int],
    distal: bool = True,
    outcome: Termination = Termination.COMPLETE,
    recoveries: tuple[tuple[int, int, RecoveryKind], ...] = (),
) -> list[Event]:
    """Events at the given frames, in SPEC order (six required, plus distal if asked: seven frames)."""
    kinds = list(ORDER)
    if not distal:
        kinds.remove(EventType.DISTAL_END_CONFIRMATION)
    out = [event(k, f, termination=outcome if k is EventType.TERMINATION else None) for k, f in zip(kinds, frames)]
    out += [event(EventType.RECOVERY, s, e, recovery_kind=k) for s, e, k in recoveries]
    return out


def hull(box: Box) -> Hull:
    ring = [[box.x0, box.y0], [box.x1, box.y0], [box.x1, box.y1], [box.x0, box.y1]]
    return Hull(
        annotation_id=f"{REC}/f{box.frame}/{box.cls.value}/{box.x0}-{box.y0}-{box.x1}-{box.y1}",
        recording_id=REC,
        frame_index=box.frame,
        instance_class=box.cls,
        track_id=0,
        hull=ring if _ccw(ring) else ring[::-1],
        centroid_x=(box.x0 + box.x1) / 2,
        centroid_y=(box.y0 + box.y1) / 2,
        area=float((box.x1 - box.x0) * (box.y1 - box.y0)),
        bbox=[box.x0, box.y0, box.x1 - box.x0, box.y1 - box.y0],
        needs_review=box.needs_review,
    )


def _ccw(ring: list[list[int]]) -> bool:
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1])) > 0


def stenosis_annotation(shape: OpeningShape = OpeningShape.CRESCENT) -> InstanceAnnotation:
    return InstanceAnnotation(
        annotation_id=f"{REC}/s",
        recording_id=REC,
        frame_index=0,
        instance_class=InstanceClass.STENOSIS,
        track_id=0,
        polygon=[[0, 0], [4, 0], [4, 4]],
        opening_shape=shape,
        source="test",
    )


def commands(frames: int, actions: list[MotionAction] | None = None) -> list[FrameRecord]:
    actions = actions or [MotionAction.FORWARD] * frames
    return [
        FrameRecord(
            recording_id=REC,
            frame_index=f,
            timestamp_s=f / 20,
            action=a,
            **dict(zip(("motor_yaw", "motor_pitch", "motor_axial_a", "motor_axial_b"), motor_command(a))),
        )
        for f, a in enumerate(actions)
    ]


def inputs(
    frames: int,
    events: list[Event],
    boxes: list[Box],
    actions: list[MotionAction] | None = None,
    width: int = 320,
    height: int = 256,
) -> EpisodeInputs:
    return EpisodeInputs(
        metadata(frames, width, height),
        events,
        [hull(b) for b in boxes],
        commands(frames, actions),
        [stenosis_annotation()],
    )
