"""Turn a simulated episode's ground truth into the annotators' reviewed CVAT task."""

from __future__ import annotations

import numpy as np

from annotator.cvat import REVIEW_LABELS, CvatShape, CvatTag, CvatTrack, CvatVideoTask
from annotator.masks import mask_polygon
from pipeline.phantom.episode import SimulatedEpisode
from pipeline.phantom.render import instance_table
from schemas.vocab import EventType, InstanceClass

OWNER = "phantom-groundtruth"  # stands in for the annotators of a lab recording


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
    return CvatVideoTask(
        episode.spec.recording_id, video_name, t, w, h, OWNER, REVIEW_LABELS, tuple(tracks), tuple(_tags(episode))
    )
