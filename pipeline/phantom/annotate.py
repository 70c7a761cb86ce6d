"""Turn a simulated episode's ground truth into the annotators' reviewed CVAT task."""
from __future__ import annotations

import cv2
import numpy as np

from annotator.cvat import CvatAttributeSpec, CvatLabel, CvatShape, CvatTag, CvatTrack, CvatVideoTask
from pipeline.phantom.episode import SimulatedEpisode
from pipeline.phantom.render import instance_table
from schemas.vocab import OPENING_SHAPE_CLASSES, EventType, InstanceClass, RecoveryKind, Termination

MIN_POLYGON_PX = 20   # instances smaller than this are not outlined
POLYGON_EPSILON_PX = 0.8
OWNER = "phantom-groundtruth"  # stands in for the annotators of a lab recording

_TAG_ATTRIBUTE = {
    EventType.TERMINATION: CvatAttributeSpec("outcome", tuple(t.value for t in Termination)),
    EventType.RECOVERY: CvatAttributeSpec("kind", tuple(k.value for k in RecoveryKind)),
}

LABELS: tuple[CvatLabel, ...] = (
    CvatLabel(InstanceClass.STENOSIS.value, "polygon",
              (CvatAttributeSpec("opening_shape", tuple(s.value for s in OPENING_SHAPE_CLASSES)),)),
    CvatLabel(InstanceClass.POLYP.value, "polygon"),
    CvatLabel(InstanceClass.ULCER.value, "polygon"),
    CvatLabel(InstanceClass.LUMEN.value, "polygon"),
    *(CvatLabel(e.value, "tag", (_TAG_ATTRIBUTE[e],) if e in _TAG_ATTRIBUTE else ()) for e in EventType),
)


def mask_polygon(mask: np.ndarray) -> np.ndarray | None:
    """Outline (k, 2) of the largest connected region of a mask, or None if too small."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    largest = max(contours, key=cv2.contourArea)
    if cv2.contourArea(largest) < MIN_POLYGON_PX:
        return None
    poly = cv2.approxPolyDP(largest, POLYGON_EPSILON_PX, True).reshape(-1, 2)
    return poly.astype(float) if len(poly) >= 3 else None


def _track(track_id: int, label: str, masks: np.ndarray, attributes: dict[str, str]) -> CvatTrack | None:
    shapes: list[CvatShape] = []
    last: np.ndarray | None = None
    for frame, mask in enumerate(masks):
        poly = mask_polygon(mask) if mask.any() else None
        if poly is not None:
            shapes.append(CvatShape(frame, poly, False, attributes))
        elif last is not None:  # CVAT marks the frame an object leaves the view
            shapes.append(CvatShape(frame, last, True, attributes))
        last = poly
    return CvatTrack(track_id, label, tuple(shapes)) if shapes else None


def _tags(episode: SimulatedEpisode) -> list[CvatTag]:
    tags = []
    for event in episode.events:
        if event.event_type is EventType.RECOVERY:
            for frame in range(event.frame_index, event.end_frame_index + 1):
                tags.append(CvatTag(frame, event.event_type.value, {"kind": event.recovery_kind.value}))
        elif event.event_type is EventType.TERMINATION:
            tags.append(CvatTag(event.frame_index, event.event_type.value, {"outcome": event.termination.value}))
        else:
            tags.append(CvatTag(event.frame_index, event.event_type.value))
    return sorted(tags, key=lambda t: (t.frame, t.label))


def reviewed_task(episode: SimulatedEpisode, video_name: str) -> CvatVideoTask:
    """The CVAT for video task an annotator would export for this recording."""
    shape = {"opening_shape": episode.spec.opening_shape.value}
    tracks = []
    for info in instance_table(episode.anatomy):
        attrs = shape if info.instance_class is InstanceClass.STENOSIS else {}
        track = _track(len(tracks), info.instance_class.value, episode.instances == info.instance_id, attrs)
        if track is not None:
            tracks.append(track)
    t, h, w = episode.instances.shape
    return CvatVideoTask(episode.spec.recording_id, video_name, t, w, h, OWNER, LABELS, tuple(tracks),
                         tuple(_tags(episode)))
