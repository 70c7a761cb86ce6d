"""Review statuses: accepted, edited, added, deleted, with IoU and the proposal link."""

from __future__ import annotations

import numpy as np
import pytest

from annotator.masks import mask_polygon
from annotator.matching import review_annotations
from annotator.review import ReviewedInstance
from pipeline.config import ReviewParams
from schemas.vocab import InstanceClass, ReviewStatus
from tests.review_fixtures import HEIGHT, WIDTH, box_mask, proposal

SIZE = {"rec-a": (HEIGHT, WIDTH)}


def reviewed(mask_or_polygon, frame=2, cls=InstanceClass.POLYP, **kw) -> ReviewedInstance:
    polygon = mask_polygon(mask_or_polygon) if mask_or_polygon.dtype == bool else mask_or_polygon
    return ReviewedInstance("rec-a", frame, cls, polygon, "test", f"element {frame}", reviewer="bob", **kw)


def test_statuses_and_ious():
    kept, moved, dropped = box_mask(4, 4, 24, 20), box_mask(30, 10, 50, 30), box_mask(40, 36, 60, 46)
    props = [proposal(kept, 2, 0), proposal(moved, 2, 1), proposal(dropped, 2, 2)]
    shifted = box_mask(34, 12, 54, 32)
    new = box_mask(2, 30, 14, 44)
    out = review_annotations(
        [reviewed(kept, track_id=7), reviewed(shifted, track_id=8), reviewed(new, track_id=9)],
        props,
        ReviewParams(),
        SIZE,
    )
    by_status = {a.review_status: a for a in out}
    assert set(by_status) == set(ReviewStatus)
    assert by_status[ReviewStatus.ACCEPTED].proposal_id == props[0].proposal_id
    assert by_status[ReviewStatus.ACCEPTED].iou_to_proposal > 0.9
    edited = by_status[ReviewStatus.EDITED]
    assert edited.proposal_id == props[1].proposal_id and 0.3 <= edited.iou_to_proposal < 0.9
    assert by_status[ReviewStatus.ADDED].proposal_id is None and by_status[ReviewStatus.ADDED].iou_to_proposal is None
    deleted = by_status[ReviewStatus.DELETED]
    assert deleted.proposal_id == props[2].proposal_id and deleted.reviewer == "bob"
    assert all(a.reviewer == "bob" for a in out)


def test_kept_link_wins_over_iou_and_classes_never_mix():
    a, b = box_mask(4, 4, 24, 20), box_mask(6, 5, 25, 21)
    props = [proposal(a, 3, 0), proposal(b, 3, 1), proposal(a, 3, 2, cls=InstanceClass.ULCER)]
    out = review_annotations(
        [reviewed(a, frame=3, proposal_id=props[1].proposal_id, needs_review=True)], props, ReviewParams(), SIZE
    )
    polyp = [x for x in out if x.proposal_id == props[1].proposal_id][0]
    assert polyp.review_status is ReviewStatus.EDITED or polyp.review_status is ReviewStatus.ACCEPTED
    assert polyp.needs_review
    statuses = {x.proposal_id: x.review_status for x in out}
    assert statuses[props[0].proposal_id] is ReviewStatus.DELETED
    assert statuses[props[2].proposal_id] is ReviewStatus.DELETED, "an ulcer proposal never matches a polyp"


def test_explicit_rejection_is_deleted_and_output_is_deterministic():
    a = box_mask(4, 4, 24, 20)
    props = [proposal(a, 1, 0)]
    revs = [reviewed(a, frame=1, proposal_id=props[0].proposal_id, deleted=True)]
    first = review_annotations(revs, props, ReviewParams(), SIZE)
    assert [x.review_status for x in first] == [ReviewStatus.DELETED]
    assert first == review_annotations(revs, props, ReviewParams(), SIZE)


@pytest.mark.parametrize("threshold, status", [(0.99, ReviewStatus.EDITED), (0.5, ReviewStatus.ACCEPTED)])
def test_accept_threshold_comes_from_params(threshold, status):
    a = box_mask(4, 4, 24, 20)
    b = a.copy()
    b[4:6, 4:24] = False
    out = review_annotations([reviewed(b)], [proposal(a, 2, 0)], ReviewParams(accept_iou=threshold), SIZE)
    assert out[0].review_status is status and np.isclose(out[0].iou_to_proposal, 0.9, atol=0.05)
