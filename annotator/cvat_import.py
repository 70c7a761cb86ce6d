"""Import reviewed annotations from CVAT 1.1 XML (for video: tracks; for images: images).

Polygons and masks (CVAT RLE) become ``ReviewedInstance``s, frame tags become
``ReviewedEvent``s (recovery tags on consecutive frames merge into one interval). What
cannot be taken — other shape types (boxes, polylines, points, skeletons, ...), unknown
labels or attribute values, bad polygons, frames past the end of the video, a track id used
twice — is reported element by element, naming the file, the frame and the element. A file
that is not well-formed XML, not CVAT 1.1, or holds a non-integer id or frame or a time that
is not ISO 8601 cannot be read at all: ``ImportFailed`` names the file, in either mode.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from annotator.geometry import checked_polygon
from annotator.masks import decode_cvat_rle, mask_polygon
from annotator.review import ImportFailed, ImportProblem, ImportResult, ReviewedEvent, ReviewedInstance
from schemas.records import RecordingMetadata
from schemas.vocab import OPENING_SHAPE_CLASSES, EventType, InstanceClass, OpeningShape, RecoveryKind, Termination

SOURCE = "cvat-1.1"
SHAPES = ("polygon", "mask")
OTHER_SHAPES = ("box", "polyline", "points", "ellipse", "cuboid", "skeleton")
_INSTANCE_LABELS = {c.value: c for c in InstanceClass}
_EVENT_LABELS = {e.value: e for e in EventType}


@dataclass(frozen=True)
class _Context:
    file: str
    recording_id: str
    width: int
    height: int
    frame_count: int | None
    reviewer: str | None
    review_time: datetime | None
    label_map: dict[str, str]

    def label(self, element: ET.Element) -> str:
        name = element.get("label", "")
        return self.label_map.get(name, name)


def read_cvat(
    path: str | Path,
    recording: RecordingMetadata | None = None,
    *,
    lenient: bool = False,
    label_map: dict[str, str] | None = None,
) -> ImportResult:
    """Reviewed instances and events of one CVAT 1.1 export.

    ``recording`` gives the image size and frame count to check against; without it the
    file's own meta is used. ``label_map`` renames a project's labels to ours (e.g.
    {"Polyp": "polyp"}). Strict mode raises ``ImportFailed`` listing every rejected
    element; lenient mode returns them in ``problems`` with every valid element kept.
    """
    path = Path(path)
    file = str(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ImportFailed([ImportProblem(file, "XML document", f"malformed XML: {exc}")]) from exc
    if root.tag != "annotations" or root.findtext("version", "").strip() != "1.1":
        raise ImportFailed([ImportProblem(file, f"<{root.tag}>", "not a CVAT 1.1 export (<annotations><version>1.1)")])
    try:
        result = _read_elements(root, _context(root, path, recording, label_map or {}))
    except _Unreadable as exc:
        raise ImportFailed([ImportProblem(file, "XML document", f"not a readable CVAT 1.1 export: {exc}")]) from exc
    if result.rejected and not lenient:
        raise ImportFailed(result.rejected)
    return result


class _Unreadable(Exception):
    """A value the CVAT 1.1 format fixes (an integer, a time) that the file does not hold."""


def _int(element: ET.Element, name: str, default: int = -1) -> int:
    value = element.get(name)
    if value is None:
        return default
    try:
        return int(value)
    except ValueError:
        raise _Unreadable(f"<{element.tag}> {name}={value!r} is not an integer") from None


def _read_elements(root: ET.Element, ctx: _Context) -> ImportResult:
    """Every track, image and frame tag of the document, rejected elements in ``problems``."""
    file = ctx.file
    result = ImportResult()
    seen: dict[int, str] = {}
    for track in root.findall("track"):
        track_id, label = _int(track, "id"), ctx.label(track)
        if track_id in seen:
            result.problems.append(
                ImportProblem(
                    file,
                    f"track {track_id} ({label!r})",
                    f"track id {track_id} is used twice (first by a {seen[track_id]!r} track): "
                    "this second track is not imported",
                )
            )
            continue
        seen[track_id] = label
        _read_track(track, ctx, result)
    for image in root.findall("image"):
        _read_image(image, ctx, result)
    _read_tags([(tag, f"<tag> #{i}") for i, tag in enumerate(root.findall("tag"))], ctx, result)
    return result


def _context(root: ET.Element, path: Path, recording: RecordingMetadata | None, label_map: dict[str, str]) -> _Context:
    task = root.find("meta/task")
    owner = root.findtext("meta/task/owner/username") or root.findtext("meta/project/owner/username")
    stamp = (root.findtext("meta/dumped") or root.findtext("meta/task/updated") or "").strip()
    try:
        review_time = datetime.fromisoformat(stamp).astimezone(UTC) if stamp else None
    except ValueError:
        raise _Unreadable(f"<meta> time {stamp!r} is not ISO 8601") from None
    if recording is not None:
        return _Context(
            str(path),
            recording.recording_id,
            recording.width,
            recording.height,
            recording.frame_count,
            owner or None,
            review_time,
            label_map,
        )
    width = _meta_int(root, "meta/task/original_size/width") or 0
    height = _meta_int(root, "meta/task/original_size/height") or 0
    stop = _meta_int(root, "meta/task/stop_frame")
    name = (task.findtext("name") if task is not None else None) or path.stem
    return _Context(
        str(path), name, width, height, stop + 1 if stop is not None else None, owner or None, review_time, label_map
    )


def _meta_int(root: ET.Element, where: str) -> int | None:
    text = (root.findtext(where) or "").strip()
    try:
        return int(text) if text else None
    except ValueError:
        raise _Unreadable(f"<{where}> {text!r} is not an integer") from None


def _attributes(element: ET.Element) -> dict[str, str]:
    return {a.get("name", ""): (a.text or "").strip() for a in element.findall("attribute")}


def _frame_problem(ctx: _Context, frame: int, element: str) -> ImportProblem | None:
    if frame < 0 or (ctx.frame_count is not None and frame >= ctx.frame_count):
        return ImportProblem(
            ctx.file, element, f"frame {frame} is past the end of the video ({ctx.frame_count} frames)", frame
        )
    return None


def _read_track(track: ET.Element, ctx: _Context, result: ImportResult) -> None:
    label, track_id = ctx.label(track), _int(track, "id")
    where = f"track {track_id} ({label!r})"
    if label not in _INSTANCE_LABELS:
        frames = sorted(_int(s, "frame") for s in track if s.tag != "attribute")
        span = f" frames {frames[0]}-{frames[-1]}" if frames else ""
        result.problems.append(
            ImportProblem(
                ctx.file,
                where + span,
                f"unknown label {label!r}; expected one of {', '.join(_INSTANCE_LABELS)}",
                frames[0] if frames else None,
            )
        )
        return
    for shape in track:
        if shape.tag == "attribute":
            continue
        frame = _int(shape, "frame")
        element = f"{where} <{shape.tag}>"
        if shape.get("outside") == "1":
            continue
        _read_shape(shape, _INSTANCE_LABELS[label], frame, track_id, element, ctx, result)


def _read_image(image: ET.Element, ctx: _Context, result: ImportResult) -> None:
    frame = _int(image, "id")
    size = (_int(image, "width", ctx.width), _int(image, "height", ctx.height))
    image_ctx = (
        ctx
        if (ctx.width, ctx.height) == size
        else _Context(ctx.file, ctx.recording_id, *size, ctx.frame_count, ctx.reviewer, ctx.review_time, ctx.label_map)
    )
    tags = []
    for i, shape in enumerate(image):
        label = ctx.label(shape)
        element = f"image {frame} <{shape.tag}> #{i} ({label!r})"
        if shape.tag == "tag":
            tags.append((shape, element))
        elif label not in _INSTANCE_LABELS:
            result.problems.append(ImportProblem(ctx.file, element, f"unknown label {label!r}", frame))
        else:
            _read_shape(shape, _INSTANCE_LABELS[label], frame, None, element, image_ctx, result)
    for tag, _ in tags:
        tag.set("frame", str(frame))
    _read_tags(tags, image_ctx, result)


def _read_shape(
    shape: ET.Element,
    cls: InstanceClass,
    frame: int,
    track_id: int | None,
    element: str,
    ctx: _Context,
    result: ImportResult,
) -> None:
    def reject(reason: str) -> None:
        result.problems.append(ImportProblem(ctx.file, element, reason, frame))

    if shape.tag not in SHAPES:
        kind = "unsupported shape" if shape.tag in OTHER_SHAPES else "unknown element"
        return reject(f"{kind} <{shape.tag}>: only polygons and masks are imported")
    if problem := _frame_problem(ctx, frame, element):
        return result.problems.append(problem)
    attrs = _attributes(shape)
    shape_value = attrs.get("opening_shape")
    opening = None
    if shape_value:
        if cls is not InstanceClass.STENOSIS or shape_value not in {s.value for s in OPENING_SHAPE_CLASSES}:
            return reject(f"opening_shape {shape_value!r} is not one of the five classes on a stenosis")
        opening = OpeningShape(shape_value)
    try:
        points = _shape_points(shape, ctx)
    except ValueError as exc:
        return reject(str(exc))
    if points is None:
        return reject("mask is empty or too small to outline")
    polygon, problem = checked_polygon(points, ctx.width, ctx.height, ctx.file, element, frame)
    if problem is not None:
        result.problems.append(problem)
    if polygon is None:
        return
    result.instances.append(
        ReviewedInstance(
            recording_id=ctx.recording_id,
            frame_index=frame,
            instance_class=cls,
            polygon=polygon,
            source=SOURCE,
            element=element,
            track_id=track_id,
            reviewer=ctx.reviewer,
            review_time=ctx.review_time,
            opening_shape=opening,
            proposal_id=attrs.get("proposal_id") or None,
            needs_review=attrs.get("needs_review", "false").lower() == "true",
        )
    )


def _shape_points(shape: ET.Element, ctx: _Context) -> np.ndarray | None:
    if shape.tag == "mask":
        box = [int(float(shape.get(k, "0"))) for k in ("left", "top", "width", "height")]
        mask = decode_cvat_rle(shape.get("rle", ""), *box, ctx.height, ctx.width)
        return mask_polygon(mask)
    text = shape.get("points", "")
    try:
        return np.array([[float(v) for v in p.split(",")] for p in text.split(";") if p], dtype=float).reshape(-1, 2)
    except ValueError as exc:
        raise ValueError(f"unreadable points {text[:40]!r}") from exc


def _read_tags(tags: list[tuple[ET.Element, str]], ctx: _Context, result: ImportResult) -> None:
    recovery: dict[RecoveryKind, list[tuple[int, str]]] = {}
    for tag, where in tags:
        label, frame = ctx.label(tag), _int(tag, "frame")
        element = f"{where} {label!r}"
        if label not in _EVENT_LABELS:
            result.problems.append(ImportProblem(ctx.file, element, f"unknown event label {label!r}", frame))
            continue
        if problem := _frame_problem(ctx, frame, element):
            result.problems.append(problem)
            continue
        event, attrs = _EVENT_LABELS[label], _attributes(tag)
        if event is EventType.RECOVERY:
            kind = attrs.get("kind", "")
            if kind not in {k.value for k in RecoveryKind}:
                result.problems.append(
                    ImportProblem(
                        ctx.file,
                        element,
                        f"recovery kind {kind!r} is not one of {', '.join(k.value for k in RecoveryKind)}",
                        frame,
                    )
                )
                continue
            recovery.setdefault(RecoveryKind(kind), []).append((frame, element))
            continue
        outcome = None
        if event is EventType.TERMINATION:
            value = attrs.get("outcome", "")
            if value not in {t.value for t in Termination}:
                result.problems.append(
                    ImportProblem(
                        ctx.file, element, f"termination outcome {value!r} is not complete or incomplete", frame
                    )
                )
                continue
            outcome = Termination(value)
        result.events.append(ReviewedEvent(ctx.recording_id, event, frame, SOURCE, element, termination=outcome))
    for kind, marks in recovery.items():
        frames = sorted(set(f for f, _ in marks))
        start = prev = frames[0]
        for frame in [*frames[1:], None]:
            if frame is not None and frame == prev + 1:
                prev = frame
                continue
            result.events.append(
                ReviewedEvent(
                    ctx.recording_id,
                    EventType.RECOVERY,
                    start,
                    SOURCE,
                    f"<tag> 'recovery' frames {start}-{prev}",
                    end_frame_index=prev,
                    recovery_kind=kind,
                )
            )
            if frame is not None:
                start = prev = frame
