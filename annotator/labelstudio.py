"""Label Studio: proposals out as tasks with predictions, the reviewed JSON export back in.

Label Studio stores polygon points in percent of the image it showed
(``original_width`` x ``original_height``): ``x_pct = 100 * x_px / width``. Result ids are
short strings, so each proposal's result id is a hash prefix of its proposal_id and the task
data keeps the mapping (``data["proposal_ids"]``); an annotation result that kept a
prediction's id is linked back to that proposal on import. Opening shape and the
needs-review flag are per-region choices, which Label Studio exports as ``choices`` results
sharing the polygon's id.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from annotator.geometry import checked_polygon
from annotator.masks import CocoRle, decode_coco_rle, mask_polygon
from annotator.review import ImportFailed, ImportProblem, ImportResult, ReviewedInstance, read_json
from schemas.records import Proposal, RecordingMetadata
from schemas.vocab import OPENING_SHAPE_CLASSES, InstanceClass, OpeningShape

SOURCE = "label-studio-json"
IMAGE = "image"  # the Image tag; task data["image"] is its URL
POLYGONS = "label"  # the PolygonLabels tag
OPENING_SHAPE = "opening_shape"  # per-region Choices, stenosis only
NEEDS_REVIEW = "needs_review"  # per-region Choices with a single flag value
NEEDS_REVIEW_CHOICE = "needs review"
RESULT_ID_CHARS = 10


def _label_config() -> str:
    labels = "\n".join(f'    <Label value="{c.value}"/>' for c in InstanceClass)
    shapes = "\n".join(f'      <Choice value="{s.value}"/>' for s in OPENING_SHAPE_CLASSES)
    return f"""<View>
  <Image name="{IMAGE}" value="$image" zoom="true" zoomControl="true"/>
  <PolygonLabels name="{POLYGONS}" toName="{IMAGE}" strokeWidth="2" opacity="0.4">
{labels}
  </PolygonLabels>
  <View visibleWhen="region-selected" whenLabelValue="{InstanceClass.STENOSIS.value}">
    <Header value="Opening shape"/>
    <Choices name="{OPENING_SHAPE}" toName="{IMAGE}" perRegion="true" choice="single-radio">
{shapes}
    </Choices>
  </View>
  <View visibleWhen="region-selected">
    <Choices name="{NEEDS_REVIEW}" toName="{IMAGE}" perRegion="true" choice="multiple">
      <Choice value="{NEEDS_REVIEW_CHOICE}"/>
    </Choices>
  </View>
</View>
"""


LABEL_CONFIG = _label_config()

ImageUrl = Callable[[str, int], str]


def result_id(proposal_id: str) -> str:
    """The short, stable Label Studio result id of a proposal (sha256 prefix)."""
    return hashlib.sha256(proposal_id.encode()).hexdigest()[:RESULT_ID_CHARS]


def polygon_result(
    region_id: str, instance_class: InstanceClass, polygon: np.ndarray, width: int, height: int
) -> dict[str, Any]:
    """A ``polygonlabels`` result for a pixel polygon on a ``width`` x ``height`` image."""
    percent = np.asarray(polygon, float) * 100.0 / np.array([width, height])
    return {
        "id": region_id,
        "type": "polygonlabels",
        "from_name": POLYGONS,
        "to_name": IMAGE,
        "original_width": width,
        "original_height": height,
        "image_rotation": 0,
        "value": {"points": percent.tolist(), "closed": True, "polygonlabels": [instance_class.value]},
    }


def labelstudio_tasks(
    proposals: Iterable[Proposal],
    metadata_by_recording: Mapping[str, RecordingMetadata],
    image_url: ImageUrl,
    stride: int = 1,
) -> list[dict[str, Any]]:
    """One task per (recording, frame) with proposals, for frames whose index is a multiple
    of ``stride``, sorted by recording and frame.

    Each task has one prediction per proposer (``model_version`` "backend:model_id", score
    the lowest proposal score) whose results are the proposals' outlines sorted by track.
    A proposal whose mask has no outline (``annotator.masks.MIN_POLYGON_PX``) is not offered.
    """
    by_frame: dict[tuple[str, int], list[Proposal]] = defaultdict(list)
    for p in proposals:
        if p.frame_index % stride == 0:
            by_frame[(p.recording_id, p.frame_index)].append(p)
    tasks = []
    for (recording_id, frame_index), group in sorted(by_frame.items()):
        meta = metadata_by_recording[recording_id]
        by_model: dict[str, list[tuple[float, dict[str, Any]]]] = defaultdict(list)
        proposal_ids = {}
        for p in sorted(group, key=lambda p: (p.track_id, p.proposal_id)):
            if (p.mask_width, p.mask_height) != (meta.width, meta.height):
                raise ValueError(
                    f"proposal {p.proposal_id}: mask is {p.mask_width}x{p.mask_height}, "
                    f"recording {recording_id} is {meta.width}x{meta.height}"
                )
            polygon = mask_polygon(decode_coco_rle(CocoRle(p.mask_rle, p.mask_height, p.mask_width)))
            if polygon is None:
                continue
            rid = result_id(p.proposal_id)
            proposal_ids[rid] = p.proposal_id
            result = polygon_result(rid, p.instance_class, polygon, meta.width, meta.height) | {"score": p.score}
            by_model[f"{p.backend.value}:{p.model_id}"].append((p.score, result))
        predictions = [
            {"model_version": version, "score": min(s for s, _ in scored), "result": [r for _, r in scored]}
            for version, scored in sorted(by_model.items())
        ]
        tasks.append(
            {
                "data": {
                    IMAGE: image_url(recording_id, frame_index),
                    "recording_id": recording_id,
                    "frame_index": frame_index,
                    "proposal_ids": proposal_ids,
                },
                "predictions": predictions,
            }
        )
    return tasks


class _Rejected(Exception):
    """An element that cannot be imported; the message is the reason."""


def _timestamp(value: object) -> datetime | None:
    """An ISO 8601 time in UTC (naive times are taken as UTC), or None if absent."""
    if value is None:
        return None
    try:
        time = datetime.fromisoformat(str(value))
    except ValueError as error:
        raise _Rejected(f"annotation time {value!r} is not ISO 8601") from error
    return time.replace(tzinfo=UTC) if time.tzinfo is None else time.astimezone(UTC)


def _annotation_time(annotation: dict[str, Any]) -> datetime | None:
    return _timestamp(annotation.get("updated_at") or annotation.get("created_at"))


def _latest_annotation(task: dict[str, Any]) -> dict[str, Any]:
    """The latest submitted (not cancelled) annotation; drafts are not reviews."""
    annotations = task.get("annotations") or []
    if not isinstance(annotations, list):
        raise _Rejected("annotations is not a list")
    submitted = [a for a in annotations if isinstance(a, dict) and not a.get("was_cancelled")]
    if not submitted:
        raise _Rejected(f"no submitted annotation ({len(annotations)} cancelled or invalid): frame not reviewed")
    oldest = datetime.min.replace(tzinfo=UTC)
    return max(enumerate(submitted), key=lambda ia: (_annotation_time(ia[1]) or oldest, ia[0]))[1]


def _reviewer(annotation: dict[str, Any]) -> str | None:
    who = annotation.get("completed_by")
    if isinstance(who, dict):
        who = who.get("email") or who.get("id")
    return None if who is None else str(who)


def _task_frame(data: object, metadata_by_recording: Mapping[str, RecordingMetadata]) -> tuple[RecordingMetadata, int]:
    if not isinstance(data, dict) or "recording_id" not in data or "frame_index" not in data:
        keys = sorted(data) if isinstance(data, dict) else []
        raise _Rejected(f"task data has no recording_id and frame_index (data keys: {', '.join(keys) or 'none'})")
    meta = metadata_by_recording.get(str(data["recording_id"]))
    if meta is None:
        raise _Rejected(f"unknown recording {data['recording_id']!r}")
    frame = data["frame_index"]
    if isinstance(frame, str) and frame.isdigit():
        frame = int(frame)
    if not isinstance(frame, int) or isinstance(frame, bool) or not 0 <= frame < meta.frame_count:
        raise _Rejected(f"frame_index {frame!r} is not a frame of {meta.recording_id} ({meta.frame_count} frames)")
    return meta, frame


def _polygon_points(result: dict[str, Any], meta: RecordingMetadata) -> tuple[InstanceClass, np.ndarray]:
    """The class and the pixel points of a ``polygonlabels`` result."""
    kind = result.get("type")
    if kind != "polygonlabels":
        raise _Rejected(f"unsupported result type {kind!r} (only polygonlabels are imported)")
    value = result.get("value")
    if not isinstance(value, dict):
        raise _Rejected("result has no value object")
    labels = value.get("polygonlabels")
    if not isinstance(labels, list) or len(labels) != 1:
        raise _Rejected(f"polygon needs exactly one label, has {labels!r}")
    if labels[0] not in {c.value for c in InstanceClass}:
        raise _Rejected(f"unknown label {labels[0]!r} (expected one of {', '.join(c.value for c in InstanceClass)})")
    if value.get("closed") is False:
        raise _Rejected("polygon is not closed")
    if result.get("image_rotation", 0) != 0:
        raise _Rejected(f"image rotated by {result['image_rotation']} degrees")
    size = (result.get("original_width", meta.width), result.get("original_height", meta.height))
    if size != (meta.width, meta.height):
        raise _Rejected(f"image was {size[0]}x{size[1]}, recording {meta.recording_id} is {meta.width}x{meta.height}")
    try:
        percent = np.asarray(value.get("points"), dtype=float)
    except (TypeError, ValueError) as error:
        raise _Rejected("points are not numbers") from error
    if percent.ndim != 2 or percent.shape[1] != 2:
        raise _Rejected("points are not a list of [x, y] pairs")
    return InstanceClass(labels[0]), percent * np.array(size, float) / 100.0


def _choice(result: dict[str, Any], allowed: Iterable[str]) -> str:
    """The single choice of a per-region ``choices`` result, which must be in ``allowed``."""
    value = result.get("value")
    choices = value.get("choices") if isinstance(value, dict) else None
    allowed = tuple(allowed)
    if not isinstance(choices, list) or len(choices) != 1 or choices[0] not in allowed:
        raise _Rejected(f"{result.get('from_name')} choices {choices!r} are not one of {', '.join(allowed)}")
    return choices[0]


@dataclass(frozen=True)
class _Frame:
    """What every region of one task shares."""

    file: str
    meta: RecordingMetadata
    frame_index: int
    reviewer: str | None
    review_time: datetime | None
    proposal_ids: Mapping[str, str]


def _attributes(
    instance_class: InstanceClass, choices: list[dict[str, Any]], element: str, frame: _Frame, out: ImportResult
) -> tuple[OpeningShape | None, bool]:
    """Opening shape and needs-review flag from a region's per-region choices."""
    opening_shape, needs_review = None, False
    for choice in choices:
        name = choice.get("from_name")
        try:
            if name == OPENING_SHAPE:
                if instance_class is not InstanceClass.STENOSIS:
                    raise _Rejected(f"opening_shape on a {instance_class.value} (stenosis only)")
                opening_shape = OpeningShape(_choice(choice, (s.value for s in OPENING_SHAPE_CLASSES)))
            elif name == NEEDS_REVIEW:
                needs_review = _choice(choice, (NEEDS_REVIEW_CHOICE,)) == NEEDS_REVIEW_CHOICE
            else:
                raise _Rejected(f"unknown per-region choices {name!r}")
        except _Rejected as error:
            out.problems.append(ImportProblem(frame.file, f"{element} {name}", str(error), frame.frame_index))
    return opening_shape, needs_review


def _read_region(
    result: dict[str, Any], choices: list[dict[str, Any]], element: str, frame: _Frame, out: ImportResult
) -> None:
    meta = frame.meta
    try:
        if result.get("type") == "choices":
            raise _Rejected(f"choices {result.get('from_name')!r} not attached to a polygon region")
        instance_class, points = _polygon_points(result, meta)
    except _Rejected as error:
        out.problems.append(ImportProblem(frame.file, element, str(error), frame.frame_index))
        return
    polygon, problem = checked_polygon(points, meta.width, meta.height, frame.file, element, frame.frame_index)
    if problem is not None:
        out.problems.append(problem)
    if polygon is None:
        return
    opening_shape, needs_review = _attributes(instance_class, choices, element, frame, out)
    out.instances.append(
        ReviewedInstance(
            recording_id=meta.recording_id,
            frame_index=frame.frame_index,
            instance_class=instance_class,
            polygon=polygon,
            source=SOURCE,
            element=element,
            reviewer=frame.reviewer,
            review_time=frame.review_time,
            opening_shape=opening_shape,
            proposal_id=frame.proposal_ids.get(result.get("id")),
            needs_review=needs_review,
        )
    )


def _read_task(
    task: object, position: int, file: str, metadata_by_recording: Mapping[str, RecordingMetadata], out: ImportResult
) -> None:
    task_id = task.get("id", f"#{position}") if isinstance(task, dict) else f"#{position}"
    try:
        if not isinstance(task, dict):
            raise _Rejected("task is not a JSON object")
        annotation = _latest_annotation(task)
        reviewer, review_time = _reviewer(annotation), _annotation_time(annotation)
        results = annotation.get("result") or []
        if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
            raise _Rejected("annotation result is not a list of objects")
    except _Rejected as error:
        out.problems.append(ImportProblem(file, f"task {task_id}", str(error)))
        return

    region_ids = {r.get("id") for r in results if r.get("type") != "choices"}
    attached: dict[object, list[dict[str, Any]]] = defaultdict(list)
    regions = []
    for index, result in enumerate(results):
        if result.get("type") == "choices" and result.get("id") in region_ids:
            attached[result.get("id")].append(result)
        else:
            regions.append((f"task {task_id} result {result.get('id', f'#{index}')}", result))
    data = task.get("data")
    try:
        meta, frame_index = _task_frame(data, metadata_by_recording)
    except _Rejected as error:
        out.problems.extend(ImportProblem(file, element, str(error)) for element, _ in regions)
        return
    out.reviewed_frames.add((meta.recording_id, frame_index))
    proposal_ids = data.get("proposal_ids")
    frame = _Frame(
        file, meta, frame_index, reviewer, review_time, proposal_ids if isinstance(proposal_ids, dict) else {}
    )
    for element, result in regions:
        _read_region(result, attached[result.get("id")], element, frame, out)


def read_labelstudio_export(
    path: str | Path, metadata_by_recording: Mapping[str, RecordingMetadata], lenient: bool = False
) -> ImportResult:
    """Reviewed instances of a Label Studio JSON export (a list of tasks).

    Each task's latest submitted annotation is its review (reviewer: ``completed_by``,
    time: ``updated_at`` or ``created_at`` in UTC). Only ``polygonlabels`` with one of our
    classes are imported; every other element is reported with the reason. Proposals the
    reviewer removed leave no instance here. Strict mode raises ``ImportFailed`` listing
    every rejected element (repairs are only reported); an unreadable file always raises.
    """
    file = str(path)
    tasks = read_json(path)
    if not isinstance(tasks, list):
        raise ImportFailed(
            [ImportProblem(file, "JSON document", f"expected a list of tasks, got {type(tasks).__name__}")]
        )
    out = ImportResult(reviewed_frames=set())
    for position, task in enumerate(tasks):
        _read_task(task, position, file, metadata_by_recording, out)
    if not lenient and out.rejected:
        raise ImportFailed(out.rejected)
    return out
