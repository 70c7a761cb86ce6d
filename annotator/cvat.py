"""CVAT for video 1.1 XML: polygon tracks per instance, frame tags for episode events.

The element and attribute layout follows CVAT's XML format page (annotations > version,
meta > task > labels, track > polygon with frame / outside / occluded / keyframe /
points / z_order, tag with frame and label). Output is deterministic: no dump times.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from annotator.masks import CocoRle, decode_coco_rle, encode_cvat_rle, mask_polygon
from schemas.atomic import atomic_path
from schemas.records import Proposal, RecordingMetadata
from schemas.vocab import OPENING_SHAPE_CLASSES, EventType, InstanceClass, RecoveryKind, Termination

CVAT_VERSION = "1.1"


@dataclass(frozen=True)
class CvatAttributeSpec:
    name: str
    values: tuple[str, ...]
    mutable: bool = False
    input_type: str = "select"


@dataclass(frozen=True)
class CvatLabel:
    name: str
    shape_type: str  # "polygon" or "tag"
    attributes: tuple[CvatAttributeSpec, ...] = ()


@dataclass(frozen=True)
class CvatShape:
    """A polygon (``points``) or, when ``mask`` is set, a CVAT RLE mask on one frame."""

    frame: int
    points: np.ndarray  # (k, 2) pixel x, y
    outside: bool = False
    attributes: dict[str, str] = field(default_factory=dict)
    mask: tuple[str, int, int, int, int] | None = None  # (rle, left, top, width, height)


@dataclass(frozen=True)
class CvatTrack:
    track_id: int
    label: str
    shapes: tuple[CvatShape, ...]


@dataclass(frozen=True)
class CvatTag:
    frame: int
    label: str
    attributes: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class CvatVideoTask:
    name: str
    source: str  # the video file the task was made from
    size: int  # frames
    width: int
    height: int
    owner: str
    labels: tuple[CvatLabel, ...]
    tracks: tuple[CvatTrack, ...]
    tags: tuple[CvatTag, ...]


_TAG_ATTRIBUTES = {
    EventType.TERMINATION: (CvatAttributeSpec("outcome", tuple(t.value for t in Termination)),),
    EventType.RECOVERY: (CvatAttributeSpec("kind", tuple(k.value for k in RecoveryKind)),),
}
_SHAPE_ATTRIBUTES = (
    CvatAttributeSpec("needs_review", ("false", "true"), mutable=True, input_type="checkbox"),
    CvatAttributeSpec("proposal_id", ("",), mutable=True, input_type="text"),
)

# The label set of every EndoCausal CVAT task: polygon/mask labels for the instance classes
# (the stenosis carries the episode's opening shape) and a frame tag per event type.
REVIEW_LABELS: tuple[CvatLabel, ...] = (
    *(
        CvatLabel(
            c.value,
            "polygon",
            (
                (CvatAttributeSpec("opening_shape", tuple(s.value for s in OPENING_SHAPE_CLASSES)),)
                if c is InstanceClass.STENOSIS
                else ()
            )
            + _SHAPE_ATTRIBUTES,
        )
        for c in InstanceClass
    ),
    *(CvatLabel(e.value, "tag", _TAG_ATTRIBUTES.get(e, ())) for e in EventType),
)


def _text(parent: ET.Element, tag: str, text: str) -> ET.Element:
    child = ET.SubElement(parent, tag)
    child.text = text
    return child


def _points(points: np.ndarray) -> str:
    return ";".join(f"{x:.2f},{y:.2f}" for x, y in np.asarray(points, dtype=float))


def cvat_video_xml(task: CvatVideoTask) -> ET.ElementTree:
    """The XML tree of a CVAT for video 1.1 export of ``task``."""
    root = ET.Element("annotations")
    _text(root, "version", CVAT_VERSION)
    meta = ET.SubElement(root, "meta")
    t = ET.SubElement(meta, "task")
    for tag, text in (
        ("name", task.name),
        ("size", str(task.size)),
        ("mode", "interpolation"),
        ("overlap", "0"),
        ("start_frame", "0"),
        ("stop_frame", str(task.size - 1)),
    ):
        _text(t, tag, text)
    labels = ET.SubElement(t, "labels")
    for label in task.labels:
        el = ET.SubElement(labels, "label")
        _text(el, "name", label.name)
        _text(el, "type", label.shape_type)
        attrs = ET.SubElement(el, "attributes")
        for spec in label.attributes:
            a = ET.SubElement(attrs, "attribute")
            _text(a, "name", spec.name)
            _text(a, "mutable", str(spec.mutable))
            _text(a, "input_type", spec.input_type)
            _text(a, "default_value", spec.values[0])
            _text(a, "values", "\n".join(spec.values))
    owner = ET.SubElement(t, "owner")
    _text(owner, "username", task.owner)
    size = ET.SubElement(t, "original_size")
    _text(size, "width", str(task.width))
    _text(size, "height", str(task.height))
    _text(meta, "source", task.source)

    for track in task.tracks:
        tr = ET.SubElement(root, "track", {"id": str(track.track_id), "label": track.label, "source": "manual"})
        for shape in track.shapes:
            common = {"frame": str(shape.frame), "outside": str(int(shape.outside)), "occluded": "0", "keyframe": "1"}
            if shape.mask is None:
                el = ET.SubElement(tr, "polygon", {**common, "points": _points(shape.points), "z_order": "0"})
            else:
                rle, left, top, width, height = shape.mask
                el = ET.SubElement(
                    tr,
                    "mask",
                    {
                        **common,
                        "rle": rle,
                        "left": str(left),
                        "top": str(top),
                        "width": str(width),
                        "height": str(height),
                        "z_order": "0",
                    },
                )
            for name, value in shape.attributes.items():
                _text(el, "attribute", value).set("name", name)
    for tag in task.tags:
        el = ET.SubElement(root, "tag", {"frame": str(tag.frame), "label": tag.label, "source": "manual"})
        for name, value in tag.attributes.items():
            _text(el, "attribute", value).set("name", name)
    ET.indent(root)
    return ET.ElementTree(root)


def write_cvat_video(task: CvatVideoTask, path: str | Path) -> None:
    """Write ``task`` as CVAT for video 1.1 XML, atomically."""
    with atomic_path(path) as tmp:
        cvat_video_xml(task).write(tmp, encoding="utf-8", xml_declaration=True)


def proposal_review_task(
    proposals: list[Proposal], recording: RecordingMetadata, tags: tuple[CvatTag, ...] = (), as_masks: bool = False
) -> CvatVideoTask:
    """A CVAT for video review task of one recording's proposals: a track per proposed
    track, each shape carrying its ``proposal_id`` so that the review keeps the link."""
    by_track: dict[int, list[Proposal]] = {}
    for p in sorted(proposals, key=lambda p: (p.track_id, p.frame_index)):
        by_track.setdefault(p.track_id, []).append(p)
    tracks = []
    for track_id, props in by_track.items():
        shapes, last = [], None
        for p in props:
            if last is not None and p.frame_index > last.frame_index + 1:  # the object left the view
                shapes.append(CvatShape(last.frame_index + 1, shapes[-1].points, True))
            mask = decode_coco_rle(CocoRle(p.mask_rle, p.mask_height, p.mask_width))
            outline = mask_polygon(mask)
            if outline is None and not as_masks:
                continue
            attrs = {"proposal_id": p.proposal_id, "needs_review": "false"}
            shapes.append(
                CvatShape(
                    p.frame_index,
                    outline if outline is not None else np.zeros((0, 2)),
                    False,
                    attrs,
                    encode_cvat_rle(mask) if as_masks else None,
                )
            )
            last = p
        if shapes:
            tracks.append(CvatTrack(track_id, props[0].instance_class.value, tuple(shapes)))
    return CvatVideoTask(
        recording.recording_id,
        "video.mp4",
        recording.frame_count,
        recording.width,
        recording.height,
        "endocausal-proposals",
        REVIEW_LABELS,
        tuple(tracks),
        tags,
    )
