"""COCO instances JSON: proposals out as review tasks, reviewed annotations back in.

Export: one file per recording; each frame with proposals is an image (``file_name``
``<recording>/<frame:06d>.png``, plus ``recording_id`` and ``frame_index``), each proposal
an annotation with its COCO RLE, score and ``proposal_id``. Import: polygon or RLE
(compressed or not) segmentations; frames are found from ``frame_index`` /
``recording_id`` on the image, else from the file name, else the image id.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from annotator.geometry import checked_polygon
from annotator.masks import CocoRle, decode_coco_rle, mask_polygon
from annotator.review import ImportFailed, ImportProblem, ImportResult, ReviewedInstance, read_json
from schemas.atomic import atomic_path
from schemas.records import Proposal, RecordingMetadata
from schemas.vocab import InstanceClass

SOURCE = "coco-instances"
CATEGORIES = [{"id": i + 1, "name": c.value, "supercategory": "lesion"} for i, c in enumerate(InstanceClass)]
_FRAME_NAME = re.compile(r"(?:^|/)(?P<rec>[A-Za-z0-9_.-]+)/(?P<frame>\d+)\.\w+$")


def coco_review_task(proposals: Iterable[Proposal], recording: RecordingMetadata) -> dict:
    """The COCO instances document of one recording's proposals."""
    category = {c["name"]: c["id"] for c in CATEGORIES}
    images, annotations = {}, []
    for p in sorted(proposals, key=lambda p: (p.frame_index, p.track_id, p.proposal_id)):
        if p.frame_index not in images:
            images[p.frame_index] = {
                "id": p.frame_index + 1,
                "file_name": f"{recording.recording_id}/{p.frame_index:06d}.png",
                "width": recording.width,
                "height": recording.height,
                "recording_id": recording.recording_id,
                "frame_index": p.frame_index,
            }
        annotations.append(
            {
                "id": len(annotations) + 1,
                "image_id": p.frame_index + 1,
                "category_id": category[p.instance_class.value],
                "segmentation": {"size": [p.mask_height, p.mask_width], "counts": p.mask_rle},
                "area": p.area,
                "bbox": p.bbox,
                "iscrowd": 0,
                "score": p.score,
                "attributes": {"proposal_id": p.proposal_id, "track_id": p.track_id, "backend": p.backend.value},
            }
        )
    return {
        "info": {"description": f"EndoCausal review task {recording.recording_id}"},
        "categories": CATEGORIES,
        "images": list(images.values()),
        "annotations": annotations,
    }


def write_coco(document: dict, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(document, indent=1, sort_keys=True) + "\n")


def read_coco(
    path: str | Path,
    recordings: dict[str, RecordingMetadata],
    *,
    default_recording: str | None = None,
    lenient: bool = False,
    label_map: dict[str, str] | None = None,
) -> ImportResult:
    """Reviewed instances of a COCO instances file (see module doc for how frames are found)."""
    file = str(path)
    doc = read_json(path)
    try:
        images = {img["id"]: img for img in doc["images"]}
        names = {c["id"]: (label_map or {}).get(c["name"], c["name"]) for c in doc["categories"]}
        annotations = doc["annotations"]
        if not isinstance(annotations, list):
            raise TypeError("annotations is not a list")
    except (KeyError, TypeError) as exc:
        raise ImportFailed([ImportProblem(file, "JSON document", f"not a COCO instances file: {exc!r}")]) from exc
    classes = {c.value: c for c in InstanceClass}
    result = ImportResult()
    for position, ann in enumerate(annotations):
        if not isinstance(ann, dict):
            result.problems.append(ImportProblem(file, f"annotation #{position}", "not a JSON object"))
            continue
        element = f"annotation {ann.get('id')}"
        image = images.get(ann.get("image_id"))
        if image is None:
            result.problems.append(ImportProblem(file, element, f"image_id {ann.get('image_id')} is not in images"))
            continue
        try:
            rec_id, frame = _frame_of(image, default_recording)
        except (TypeError, ValueError):
            result.problems.append(ImportProblem(file, element, f"image {image['id']} names no frame number"))
            continue
        if rec_id not in recordings:
            result.problems.append(
                ImportProblem(file, element, f"image {image['id']} belongs to no known recording ({rec_id!r})", frame)
            )
            continue
        meta = recordings[rec_id]
        label = names.get(ann.get("category_id"), "")
        if label not in classes:
            result.problems.append(ImportProblem(file, element, f"unknown label {label!r}", frame))
            continue
        if not 0 <= frame < meta.frame_count:
            result.problems.append(
                ImportProblem(
                    file, element, f"frame {frame} is past the end of the video ({meta.frame_count} frames)", frame
                )
            )
            continue
        polygon = _segmentation_polygon(ann.get("segmentation"), meta, file, element, frame, result)
        if polygon is None:
            continue
        attrs = ann.get("attributes") or {}
        result.instances.append(
            ReviewedInstance(
                recording_id=rec_id,
                frame_index=frame,
                instance_class=classes[label],
                polygon=polygon,
                source=SOURCE,
                element=element,
                track_id=attrs.get("track_id"),
                proposal_id=attrs.get("proposal_id"),
                reviewer=attrs.get("reviewer"),
                needs_review=bool(attrs.get("needs_review", False)),
            )
        )
    if result.rejected and not lenient:
        raise ImportFailed(result.rejected)
    return result


def _frame_of(image: dict, default_recording: str | None) -> tuple[str | None, int]:
    if "frame_index" in image:
        return image.get("recording_id", default_recording), int(image["frame_index"])
    match = _FRAME_NAME.search(str(image.get("file_name", "")))
    if match:
        return match["rec"], int(match["frame"])
    return default_recording, int(image["id"])


def _segmentation_polygon(
    seg, meta: RecordingMetadata, file: str, element: str, frame: int, result: ImportResult
) -> np.ndarray | None:
    def reject(reason: str) -> None:
        result.problems.append(ImportProblem(file, element, reason, frame))

    if isinstance(seg, dict):
        try:
            counts = seg["counts"]
            h, w = (int(v) for v in seg["size"])
            mask = decode_coco_rle(CocoRle(counts, h, w))
        except (KeyError, TypeError, ValueError) as exc:
            return reject(f"unreadable RLE segmentation: {exc!r}")
        if (h, w) != (meta.height, meta.width):
            return reject(f"RLE size {w}x{h} differs from the {meta.width}x{meta.height} video")
        outline = mask_polygon(mask)
        return outline if outline is not None else reject("RLE mask is empty or too small to outline")
    if not isinstance(seg, list) or not seg:
        return reject("no segmentation (boxes alone are not imported)")
    kept = []
    for part in seg:
        if not isinstance(part, list) or len(part) % 2:
            reject("polygon segmentation is not a flat list of x, y pairs")
            continue
        polygon, problem = checked_polygon(np.asarray(part, float), meta.width, meta.height, file, element, frame)
        if problem is not None:
            result.problems.append(problem)
        if polygon is not None:
            kept.append(polygon)
    if len(kept) > 1:
        result.problems.append(
            ImportProblem(file, element, f"{len(kept)} polygon parts: kept the largest", frame, repaired=True)
        )
    return max(kept, key=_area) if kept else None


def _area(polygon: np.ndarray) -> float:
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))
