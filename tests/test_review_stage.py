"""The review-import stage: reviewed files matched to proposals, strict and lenient."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from annotator.cvat import CvatShape, CvatTag, CvatTrack, proposal_review_task, write_cvat_video
from annotator.review import ImportFailed
from pipeline.config import load_params
from pipeline.stages.ingest import ingest
from pipeline.stages.review_import import review_import
from schemas.records import Event, InstanceAnnotation, Proposal, RecordingMetadata
from schemas.tables import read_records, write_table
from schemas.vocab import EventType, InstanceClass, ReviewStatus
from tests.review_fixtures import box_mask, proposal


@pytest.fixture
def project(tmp_path, write_recording):
    """An ingested recording, its proposals, and a reviewed CVAT file that corrects them."""
    write_recording("rec-a", frames=10, width=64, height=48)
    params = load_params("params.yaml")
    ingest(tmp_path / "raw", tmp_path / "ingest", params.ingest, params.executor)
    meta = read_records(tmp_path / "ingest" / "recordings.parquet", RecordingMetadata)[0]
    props = [proposal(box_mask(4, 4, 24, 20), f, 0) for f in range(2, 6)]
    props += [proposal(box_mask(40, 30, 60, 46), 3, 1, InstanceClass.ULCER)]
    write_table(props, Proposal, tmp_path / "proposals.parquet")
    task = proposal_review_task(props, meta, (CvatTag(1, "usable_view"),))
    polyp, ulcer = task.tracks
    moved = CvatShape(4, polyp.shapes[2].points + [12, 6], False, dict(polyp.shapes[2].attributes))
    added = CvatTrack(5, "lumen", (CvatShape(7, np.array([[20, 20], [40, 20], [40, 40], [20, 40]], float)),))
    reviewed = task.__class__(
        **{**task.__dict__, "tracks": (CvatTrack(0, "polyp", (*polyp.shapes[:2], moved, polyp.shapes[3])), added)}
    )  # the ulcer was deleted
    (tmp_path / "reviewed").mkdir()
    write_cvat_video(reviewed, tmp_path / "reviewed" / "rec-a.xml")
    return tmp_path, params, props


def test_review_import_gives_every_status(project):
    root, params, props = project
    summary = review_import(
        root / "reviewed", root / "ingest", root / "proposals.parquet", root / "review", params.review
    )
    rows = read_records(root / "review" / "instances.parquet", InstanceAnnotation)
    status = {(r.frame_index, r.instance_class): r.review_status for r in rows}
    assert status[(2, InstanceClass.POLYP)] is ReviewStatus.ACCEPTED
    assert status[(4, InstanceClass.POLYP)] is ReviewStatus.EDITED
    assert status[(7, InstanceClass.LUMEN)] is ReviewStatus.ADDED
    assert status[(3, InstanceClass.ULCER)] is ReviewStatus.DELETED
    linked = {r.proposal_id for r in rows if r.proposal_id}
    assert linked == {p.proposal_id for p in props}, "the imported table keeps the link to every proposal"
    events = read_records(root / "review" / "events.parquet", Event)
    assert [(e.event_type, e.frame_index) for e in events] == [(EventType.USABLE_VIEW, 1)]
    assert summary.statuses == {"accepted": 3, "edited": 1, "added": 1, "deleted": 1}
    assert "| rec-a | 3 | 1 | 1 | 1 | 0 |" in (root / "review" / "report.md").read_text()


def _digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir())}


def test_strict_failure_leaves_outputs_and_lenient_quarantines(project):
    root, params, _ = project
    review_import(root / "reviewed", root / "ingest", root / "proposals.parquet", root / "review", params.review)
    before = _digest(root / "review")
    xml = root / "reviewed" / "rec-a.xml"
    xml.write_text(xml.read_text().replace('label="lumen"', 'label="tumour"'))
    with pytest.raises(ImportFailed, match=r"rec-a.xml: frame 7 track 5 \('tumour'\).*unknown label"):
        review_import(root / "reviewed", root / "ingest", root / "proposals.parquet", root / "review", params.review)
    assert _digest(root / "review") == before, "a failed import leaves the previous output untouched"
    lenient = params.review.model_copy(update={"lenient": True})
    summary = review_import(root / "reviewed", root / "ingest", root / "proposals.parquet", root / "review", lenient)
    assert summary.problems == 1 and "added" not in summary.statuses
    assert "unknown label 'tumour'" in (root / "review" / "report.md").read_text()


def test_a_recording_without_a_reviewed_file_is_an_error(project):
    root, params, _ = project
    (root / "reviewed" / "rec-a.xml").unlink()
    with pytest.raises(ImportFailed, match="rec-a: rejected: no reviewed cvat file"):
        review_import(root / "reviewed", root / "ingest", root / "proposals.parquet", root / "review", params.review)
