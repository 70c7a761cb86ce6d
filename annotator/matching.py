"""Match reviewed instances to the proposals they correct, and give each its review status.

Per recording, frame and class: a reviewed instance that kept its proposal's id (the tool
preserved the link) is paired with it; the rest are paired greedily by mask IoU, best
first, down to ``match_iou``. A pair is ``accepted`` at IoU >= ``accept_iou`` and
``edited`` below; a reviewed instance without a pair is ``added``; a proposal without one
(or one the reviewer explicitly rejected) is ``deleted``.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from pycocotools import mask as coco_mask

from annotator.masks import CocoRle, decode_coco_rle, encode_coco_rle, mask_polygon, polygon_mask
from annotator.review import ReviewedInstance
from schemas.records import InstanceAnnotation, Proposal
from schemas.vocab import InstanceClass, ReviewStatus

_Key = tuple[str, int, InstanceClass]


class MatchThresholds(Protocol):
    """The two IoU thresholds of matching (the pipeline's ``review`` parameters have them)."""

    match_iou: float
    accept_iou: float


def _polygon_rle(polygon: np.ndarray, height: int, width: int) -> dict:
    """RLE of a polygon rasterised like every outline here was made (boundary pixels in),
    so that mask -> polygon -> mask comes back to the same pixels."""
    rle = encode_coco_rle(polygon_mask(polygon, height, width))
    return {"size": [rle.height, rle.width], "counts": rle.counts.encode("ascii")}


def _proposal_rle(p: Proposal) -> dict:
    return {"size": [p.mask_height, p.mask_width], "counts": p.mask_rle.encode("ascii")}


def proposal_iou(polygons: Sequence[ArrayLike], proposals: Sequence[Proposal], height: int, width: int) -> np.ndarray:
    """Mask IoU of each reviewed polygon with each proposal's mask, (len(polygons), len(proposals))."""
    if not polygons or not proposals:
        return np.zeros((len(polygons), len(proposals)))
    return np.asarray(
        coco_mask.iou(
            [_polygon_rle(np.asarray(polygon), height, width) for polygon in polygons],
            [_proposal_rle(p) for p in proposals],
            [0] * len(proposals),
        )
    ).reshape(len(polygons), len(proposals))


def review_status(iou: float, deleted: bool, params: MatchThresholds) -> ReviewStatus:
    """The status of a reviewed instance paired with a proposal at mask IoU ``iou``."""
    if deleted:
        return ReviewStatus.DELETED
    return ReviewStatus.ACCEPTED if iou >= params.accept_iou else ReviewStatus.EDITED


def _annotation(
    r: ReviewedInstance,
    status: ReviewStatus,
    proposal: Proposal | None,
    iou: float | None,
    polygon: np.ndarray | None = None,
) -> InstanceAnnotation:
    ident = f"t{r.track_id}" if r.track_id is not None else "e" + hashlib.sha1(r.element.encode()).hexdigest()[:10]
    return InstanceAnnotation(
        annotation_id=f"{r.recording_id}/f{r.frame_index}/{r.instance_class.value}/{ident}",
        recording_id=r.recording_id,
        frame_index=r.frame_index,
        instance_class=r.instance_class,
        track_id=r.track_id if r.track_id is not None else -1,
        polygon=np.asarray(r.polygon if polygon is None else polygon).tolist(),
        opening_shape=r.opening_shape,
        source=r.source,
        reviewer=r.reviewer,
        review_time=r.review_time,
        review_status=status,
        proposal_id=proposal.proposal_id if proposal else None,
        iou_to_proposal=None if iou is None else round(float(iou), 6),
        needs_review=r.needs_review,
    )


def _deleted(p: Proposal, like: ReviewedInstance | None) -> InstanceAnnotation | None:
    polygon = mask_polygon(decode_coco_rle(CocoRle(p.mask_rle, p.mask_height, p.mask_width)))
    if polygon is None:
        return None
    return InstanceAnnotation(
        annotation_id=f"{p.proposal_id}/deleted",
        recording_id=p.recording_id,
        frame_index=p.frame_index,
        instance_class=p.instance_class,
        track_id=p.track_id,
        polygon=polygon.tolist(),
        source=like.source if like else "review",
        reviewer=like.reviewer if like else None,
        review_time=like.review_time if like else None,
        review_status=ReviewStatus.DELETED,
        proposal_id=p.proposal_id,
        iou_to_proposal=None,
        needs_review=False,
    )


def review_annotations(
    reviewed: Iterable[ReviewedInstance],
    proposals: Iterable[Proposal],
    params: MatchThresholds,
    size: dict[str, tuple[int, int]],
) -> list[InstanceAnnotation]:
    """Reviewed instances with status, proposal link and IoU, plus the deleted proposals.

    ``size`` maps each recording id to its (height, width).
    """
    by_key: dict[_Key, list[ReviewedInstance]] = defaultdict(list)
    for r in reviewed:
        by_key[(r.recording_id, r.frame_index, r.instance_class)].append(r)
    props: dict[_Key, list[Proposal]] = defaultdict(list)
    for p in proposals:
        props[(p.recording_id, p.frame_index, p.instance_class)].append(p)
    reviewer_of = {k[0]: rs[0] for k, rs in by_key.items()}
    out: list[InstanceAnnotation] = []
    for key in sorted(set(by_key) | set(props), key=lambda k: (k[0], k[1], k[2].value)):
        revs, cands = by_key.get(key, []), props.get(key, [])
        out += _match_group(revs, cands, params, size[key[0]], reviewer_of.get(key[0]))
    return out


def _match_group(
    revs: list[ReviewedInstance],
    cands: list[Proposal],
    params: MatchThresholds,
    size: tuple[int, int],
    reviewer: ReviewedInstance | None,
) -> list[InstanceAnnotation]:
    height, width = size
    iou = proposal_iou([r.polygon for r in revs], cands, height, width)
    index = {p.proposal_id: j for j, p in enumerate(cands)}
    pair: dict[int, int] = {}
    for i, r in enumerate(revs):
        if r.proposal_id in index and index[r.proposal_id] not in pair.values():
            pair[i] = index[r.proposal_id]
    order = sorted(((iou[i, j], i, j) for i in range(len(revs)) for j in range(len(cands))), key=lambda t: -t[0])
    for value, i, j in order:
        if value < params.match_iou:
            break
        if i not in pair and j not in pair.values():
            pair[i] = j
    out = []
    for i, r in enumerate(revs):
        if i not in pair:
            out.append(_annotation(r, ReviewStatus.ADDED, None, None))
            continue
        j = pair[i]
        out.append(_annotation(r, review_status(iou[i, j], r.deleted, params), cands[j], iou[i, j]))
    paired = set(pair.values())
    out += [a for j, p in enumerate(cands) if j not in paired if (a := _deleted(p, reviewer)) is not None]
    return out
