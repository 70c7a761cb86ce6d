"""COCO instances: proposals out and back in, other tools' files, broken elements."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import pytest

from annotator.coco import coco_review_task, read_coco, write_coco
from annotator.matching import review_annotations
from annotator.review import ImportFailed
from pipeline.config import ReviewParams
from schemas.vocab import InstanceClass, ReviewStatus
from tests.review_fixtures import HEIGHT, WIDTH, assert_unreadable, box_mask, broken_copy, metadata, proposal

INTEROP = Path(__file__).resolve().parents[2] / "shared" / "interop" / "coco" / "instances_train.json"


def test_export_import_round_trip_accepts_every_proposal(tmp_path):
    props = [proposal(box_mask(4, 4, 24, 20), 1, 0), proposal(box_mask(30, 10, 50, 30), 4, 1, InstanceClass.LUMEN)]
    path = tmp_path / "rec-a.json"
    write_coco(coco_review_task(props, metadata()), path)
    result = read_coco(path, {"rec-a": metadata()})
    assert [(i.frame_index, i.instance_class, i.proposal_id) for i in result.instances] == [
        (1, InstanceClass.POLYP, props[0].proposal_id),
        (4, InstanceClass.LUMEN, props[1].proposal_id),
    ]
    out = review_annotations(result.instances, props, ReviewParams(), {"rec-a": (HEIGHT, WIDTH)})
    assert {a.review_status for a in out} == {ReviewStatus.ACCEPTED}


def test_broken_annotations_are_named(tmp_path):
    doc = coco_review_task([proposal(box_mask(4, 4, 24, 20), 1, 0)], metadata())
    base = doc["annotations"][0]
    doc["annotations"] += [
        {**base, "id": 2, "segmentation": [[1, 1, 5, 5]]},
        {**base, "id": 3, "segmentation": [[1, 1, 200, 1, 5, 5]]},
        {**base, "id": 4, "category_id": 99},
        {**base, "id": 5, "segmentation": []},
        {**base, "id": 6, "image_id": 77},
    ]
    doc["images"].append({"id": 99, "file_name": "rec-a/000050.png", "width": WIDTH, "height": HEIGHT})
    doc["annotations"].append({**base, "id": 7, "image_id": 99})
    path = tmp_path / "rec-a.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ImportFailed) as failed:
        read_coco(path, {"rec-a": metadata()})
    text = "\n".join(map(str, failed.value.problems))
    for needle in (
        "annotation 2: rejected: polygon has 2 point(s)",
        "annotation 3: rejected: point (200, 1)",
        "annotation 4: rejected: unknown label",
        "annotation 5: rejected: no segmentation",
        "annotation 6: rejected: image_id 77",
        "frame 50 annotation 7: rejected: frame 50 is past the end",
    ):
        assert needle in text, needle
    lenient = read_coco(path, {"rec-a": metadata()}, lenient=True)
    assert [i.element for i in lenient.instances] == ["annotation 1"]


UNREADABLE = {  # files broken the ways files break, most from the real one; what the error says
    "truncated": (lambda real: real[: len(real) // 2], "malformed JSON: Expecting"),
    "empty": (lambda real: b"", "malformed JSON: Expecting value"),
    "not JSON": (
        lambda real: (INTEROP.parents[1] / "cvat" / "for_video_annotations.xml").read_bytes(),
        "malformed JSON",
    ),
    "not UTF-8": (
        lambda real: real.replace(b'"name":"a"', '"name":"\xe9"'.encode("latin-1")),
        "malformed JSON: 'utf-8'",
    ),
    "nested too deep": (lambda real: b"[" * 100_000 + b"]" * 100_000, "malformed JSON: maximum recursion depth"),
    "a list": (lambda real: json.dumps(json.loads(real)["annotations"]).encode(), "not a COCO instances file"),
    "annotations not a list": (
        lambda real: json.dumps({**json.loads(real), "annotations": 3}).encode(),
        "not a COCO instances file: TypeError",
    ),
}


@pytest.mark.parametrize("kind", UNREADABLE)
@pytest.mark.parametrize("lenient", [False, True])
def test_an_unreadable_file_fails_naming_it_in_either_mode(tmp_path, kind, lenient):
    breaks, says = UNREADABLE[kind]
    path = broken_copy(INTEROP, breaks, tmp_path / "rec-a.json")
    assert_unreadable(partial(read_coco, recordings={"rec-a": metadata()}, lenient=lenient), path, says)


def test_annotations_that_are_not_objects_or_name_no_frame_are_quarantined(tmp_path):
    doc = json.loads(INTEROP.read_text()) if INTEROP.exists() else pytest.skip(f"{INTEROP} is not present")
    doc["images"][0]["id"] = doc["annotations"][0]["image_id"] = "five"  # a.jpg names no frame either
    doc["annotations"].insert(0, 7)
    path = tmp_path / "rec-a.json"
    path.write_text(json.dumps(doc))
    result = read_coco(path, {"rec-a": metadata()}, default_recording="rec-a", lenient=True)
    text = [str(p) for p in result.rejected]
    assert text[0].endswith("annotation #0: rejected: not a JSON object")
    assert text[1].endswith("annotation 1: rejected: image five names no frame number")


def test_another_tools_file_is_read_element_by_element():
    if not INTEROP.exists():
        pytest.skip(f"{INTEROP} is not present")
    result = read_coco(
        INTEROP,
        {"a": metadata("a")},
        default_recording="a",
        lenient=True,
        label_map={"a": "polyp", "b": "ulcer", "c": "stenosis"},
    )
    assert not result.instances
    assert [p.reason for p in result.rejected] == ["no segmentation (boxes alone are not imported)"]
