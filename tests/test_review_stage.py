"""The review-import stage: reviewed files matched to proposals, strict and lenient; in lenient
mode an unreadable file is set aside and its recording left out, with the reason."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from annotator.coco import coco_review_task, write_coco
from annotator.cvat import CvatShape, CvatTag, CvatTrack, proposal_review_task, write_cvat_video
from annotator.labelstudio import labelstudio_tasks
from annotator.review import ImportFailed
from pipeline.config import load_params
from pipeline.stages.ingest import ingest
from pipeline.stages.review_import import review_import
from schemas.records import Event, ExcludedRecording, InstanceAnnotation, Proposal, RecordingMetadata
from schemas.tables import read_records, write_table
from schemas.vocab import EventType, InstanceClass, ReviewStatus
from tests.review_fixtures import box_mask, broken_copy, proposal
from tests.test_labelstudio import image_url, simulated_export, write_json

INTEROP = Path(__file__).resolve().parents[2] / "shared" / "interop"
REAL = {  # another tool's real file of each format, broken below as files break
    "cvat": INTEROP / "cvat" / "for_video_annotations.xml",
    "coco": INTEROP / "coco" / "instances_train.json",
    "labelstudio": INTEROP / "label-studio" / "data_polygons.json",
}
SUFFIX = {"cvat": ".xml", "coco": ".json", "labelstudio": ".json"}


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


@pytest.fixture
def pair(tmp_path, write_recording):
    """Two ingested recordings with proposals, and the reviewer's acceptance of each recording's
    proposals in every format: ``reviewed/<format>/<recording>.xml`` or ``.json``."""
    for recording in ("rec-a", "rec-b"):
        write_recording(recording, frames=10, width=64, height=48)
    params = load_params("params.yaml")
    ingest(tmp_path / "raw", tmp_path / "ingest", params.ingest, params.executor)
    metas = {m.recording_id: m for m in read_records(tmp_path / "ingest" / "recordings.parquet", RecordingMetadata)}
    props = [proposal(box_mask(4, 4, 24, 20), f, 0, recording_id=r) for r in metas for f in (2, 3)]
    write_table(props, Proposal, tmp_path / "proposals.parquet")
    reviewed = tmp_path / "reviewed"
    (reviewed / "labelstudio").mkdir(parents=True)
    for recording, meta in metas.items():
        mine = [p for p in props if p.recording_id == recording]
        write_cvat_video(proposal_review_task(mine, meta), reviewed / "cvat" / f"{recording}.xml")
        write_coco(coco_review_task(mine, meta), reviewed / "coco" / f"{recording}.json")
        tasks = labelstudio_tasks(mine, metas, image_url)
        write_json(reviewed / "labelstudio" / f"{recording}.json", simulated_export(tasks))
    return tmp_path, params


def _run(root: Path, format: str, lenient: bool, **update):
    review = load_params("params.yaml").review.model_copy(update={"format": format, "lenient": lenient, **update})
    return review_import(
        root / "reviewed" / format, root / "ingest", root / "proposals.parquet", root / "review", review
    )


TRUNCATED = {  # the element and the start of the reason that name a truncated file
    "cvat": ("XML document", "malformed XML: no element found"),
    "coco": ("JSON document", "malformed JSON: "),
    "labelstudio": ("JSON document", "malformed JSON: "),
}


@pytest.mark.parametrize("format", TRUNCATED)
def test_an_unreadable_file_fails_strict_and_lenient_leaves_its_recording_out(pair, format):
    root, _ = pair
    bad = root / "reviewed" / format / f"rec-b{SUFFIX[format]}"
    broken_copy(REAL[format], lambda real: real[: len(real) // 2], bad)
    element, reason = TRUNCATED[format]
    with pytest.raises(ImportFailed, match=re.escape(f"{bad}: {element}: rejected: {reason}")):
        _run(root, format, lenient=False)
    assert not (root / "review").exists(), "strict mode writes nothing"

    summary = _run(root, format, lenient=True)
    assert summary.excluded == ["rec-b"] and "1 left out: rec-b" in str(summary)
    kept = read_records(root / "review" / "recordings.parquet", RecordingMetadata)
    assert [m.recording_id for m in kept] == ["rec-a"], "the other recording imports"
    instances = read_records(root / "review" / "instances.parquet", InstanceAnnotation)
    assert [(i.recording_id, i.review_status) for i in instances] == [("rec-a", ReviewStatus.ACCEPTED)] * 2
    [excluded] = read_records(root / "review" / "excluded.parquet", ExcludedRecording)
    report = (root / "review" / "report.md").read_text()
    if format == "labelstudio":  # an export may hold any recording: this one's is unknown
        assert excluded == ExcludedRecording(
            recording_id="rec-b", reason=f"no submitted task of it in the Label Studio exports read (not read: {bad})"
        )
        assert f"- {bad} (recordings unknown): {element}: {reason}" in report
    else:
        assert excluded.file == str(bad) and excluded.reason.startswith(f"{element}: {reason}")
        assert f"- {bad} (recording rec-b): {excluded.reason}" in report
    assert "## Recordings left out of the dataset (1)" in report
    assert "- rec-b: " + (f"{bad}: " if excluded.file else "") + excluded.reason in report


def test_lenient_mode_leaves_out_a_recording_without_a_reviewed_file(pair):
    root, _ = pair
    (root / "reviewed" / "cvat" / "rec-a.xml").unlink()
    summary = _run(root, "cvat", lenient=True)
    assert summary.excluded == ["rec-a"]
    [excluded] = read_records(root / "review" / "excluded.parquet", ExcludedRecording)
    assert excluded.reason == "recording rec-a: no reviewed cvat file for this recording"


def test_lenient_mode_fails_when_no_recording_has_a_readable_review(pair):
    root, _ = pair
    for recording in ("rec-a", "rec-b"):
        broken_copy(REAL["coco"], lambda real: b"", root / "reviewed" / "coco" / f"{recording}.json")
    with pytest.raises(ImportFailed, match="(?s)rec-a.json: JSON document.*rec-b.json: JSON document"):
        _run(root, "coco", lenient=True)
    assert not (root / "review").exists()
