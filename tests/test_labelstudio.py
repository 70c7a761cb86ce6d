"""Label Studio tasks out and JSON exports back in, without a server."""

from __future__ import annotations

import copy
import json
import xml.etree.ElementTree as ET
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from annotator.labelstudio import (
    LABEL_CONFIG,
    NEEDS_REVIEW,
    NEEDS_REVIEW_CHOICE,
    OPENING_SHAPE,
    SOURCE,
    labelstudio_tasks,
    polygon_result,
    read_labelstudio_export,
    result_id,
)
from annotator.masks import CocoRle, decode_coco_rle, mask_polygon
from annotator.review import ImportFailed
from schemas.records import Intrinsics, Proposal, RecordingMetadata, RecordingSource
from schemas.vocab import OPENING_SHAPE_CLASSES, InstanceClass, Organ
from tests.review_fixtures import assert_unreadable, proposal

INTEROP = Path("/work/shared/interop/label-studio/data_polygons.json")
WIDTH, HEIGHT = 96, 72
RECORDING = "rec-ls"
REVIEWER = "reviewer@example.org"


def recording_metadata(recording_id: str = RECORDING, width: int = WIDTH, height: int = HEIGHT) -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=recording_id,
        organ=Organ.COLON,
        fps=20,
        width=width,
        height=height,
        frame_count=10,
        intrinsics=Intrinsics(fx=80.0, fy=80.0, cx=width / 2, cy=height / 2),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
    )


def disc(cx: float, cy: float, rx: float, ry: float) -> np.ndarray:
    ys, xs = np.mgrid[:HEIGHT, :WIDTH]
    return ((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2 <= 1


def make_proposal(
    mask: np.ndarray, instance_class: InstanceClass, track_id: int, frame_index: int, score: float = 0.8
) -> Proposal:
    return proposal(mask, frame_index, track_id, instance_class, RECORDING, score)


def frame_proposals() -> list[Proposal]:
    """Frame 0: polyp, ulcer, stenosis; frame 3: lumen, polyp; frame 5: polyp."""
    return [
        make_proposal(disc(20, 20, 9, 7), InstanceClass.POLYP, 0, 0, 0.9),
        make_proposal(disc(70, 20, 12, 8), InstanceClass.ULCER, 1, 0, 0.6),
        make_proposal(disc(48, 50, 14, 10), InstanceClass.STENOSIS, 2, 0, 0.7),
        make_proposal(disc(50, 40, 20, 15), InstanceClass.LUMEN, 3, 3, 0.5),
        make_proposal(disc(20, 20, 9, 7), InstanceClass.POLYP, 0, 3, 0.95),
        make_proposal(disc(22, 22, 9, 7), InstanceClass.POLYP, 0, 5, 0.9),
    ]


def image_url(recording_id: str, frame_index: int) -> str:
    return f"/data/local-files/?d=frames/{recording_id}/{frame_index:06d}.png"


def simulated_export(tasks: list[dict[str, Any]], edit: Any = None) -> list[dict[str, Any]]:
    """A Label Studio export in which a reviewer submitted each task's predictions
    (``edit(task, results)`` may change them first)."""
    exported = []
    for task_id, task in enumerate(copy.deepcopy(tasks), start=1):
        results = [r for p in task["predictions"] for r in p["result"]]
        if edit is not None:
            results = edit(task, results)
        exported.append(
            {
                "id": task_id,
                "data": task["data"],
                "predictions": [],
                "annotations": [
                    {
                        "id": 100 + task_id,
                        "completed_by": {"id": 7, "email": REVIEWER},
                        "result": results,
                        "was_cancelled": False,
                        "created_at": "2025-03-01T09:00:00.000000Z",
                        "updated_at": "2025-03-01T10:30:00.123456+01:00",
                    }
                ],
            }
        )
    return exported


def write_json(path: Path, content: object) -> Path:
    path.write_text(json.dumps(content))
    return path


@pytest.fixture
def metadata() -> dict[str, RecordingMetadata]:
    return {RECORDING: recording_metadata()}


def test_label_config_has_our_vocabulary() -> None:
    root = ET.fromstring(LABEL_CONFIG)
    assert [e.get("value") for e in root.iter("Label")] == [c.value for c in InstanceClass]
    choices = {e.get("name"): [c.get("value") for c in e.iter("Choice")] for e in root.iter("Choices")}
    assert choices == {OPENING_SHAPE: [s.value for s in OPENING_SHAPE_CLASSES], NEEDS_REVIEW: [NEEDS_REVIEW_CHOICE]}
    assert all(e.get("perRegion") == "true" for e in root.iter("Choices"))


def test_tasks_one_per_frame_with_predictions_in_percent(metadata: dict[str, RecordingMetadata]) -> None:
    proposals = frame_proposals()
    tasks = labelstudio_tasks(reversed(proposals), metadata, image_url)
    assert tasks == labelstudio_tasks(proposals, metadata, image_url)  # order does not matter
    assert [(t["data"]["recording_id"], t["data"]["frame_index"]) for t in tasks] == [(RECORDING, f) for f in (0, 3, 5)]
    first = tasks[0]
    assert first["data"]["image"] == image_url(RECORDING, 0)
    [prediction] = first["predictions"]
    assert prediction["model_version"] == "classical:test"
    assert prediction["score"] == 0.6
    results = prediction["result"]
    assert [r["value"]["polygonlabels"] for r in results] == [["polyp"], ["ulcer"], ["stenosis"]]
    assert first["data"]["proposal_ids"] == {result_id(p.proposal_id): p.proposal_id for p in proposals[:3]}
    assert [r["id"] for r in results] == [result_id(p.proposal_id) for p in proposals[:3]]
    assert all(len(r["id"]) == 10 for r in results)
    polyp = np.array(results[0]["value"]["points"]) * [WIDTH, HEIGHT] / 100
    np.testing.assert_allclose(polyp, mask_polygon(disc(20, 20, 9, 7)))
    assert (results[0]["original_width"], results[0]["original_height"]) == (WIDTH, HEIGHT)
    json.dumps(tasks)  # plain JSON


def test_tasks_at_a_stride(metadata: dict[str, RecordingMetadata]) -> None:
    tasks = labelstudio_tasks(frame_proposals(), metadata, image_url, stride=5)
    assert [t["data"]["frame_index"] for t in tasks] == [0, 5]


def test_tasks_reject_a_mask_of_another_size(metadata: dict[str, RecordingMetadata]) -> None:
    with pytest.raises(ValueError, match="mask is 96x72, recording rec-ls is 64x48"):
        labelstudio_tasks(frame_proposals(), {RECORDING: recording_metadata(width=64, height=48)}, image_url)


def test_round_trip_of_accepted_predictions(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    proposals = frame_proposals()
    tasks = labelstudio_tasks(proposals, metadata, image_url)
    path = write_json(tmp_path / "export.json", simulated_export(tasks))
    result = read_labelstudio_export(path, metadata)
    assert result.problems == []
    expected = sorted(proposals, key=lambda p: (p.frame_index, p.track_id))
    assert [(i.frame_index, i.instance_class, i.proposal_id) for i in result.instances] == [
        (p.frame_index, p.instance_class, p.proposal_id) for p in expected
    ]
    for instance, expected_proposal in zip(result.instances, expected, strict=True):
        outline = mask_polygon(decode_coco_rle(CocoRle(expected_proposal.mask_rle, HEIGHT, WIDTH)))
        np.testing.assert_allclose(instance.polygon, outline, atol=1e-9)
        assert instance.source == SOURCE and instance.recording_id == RECORDING
        assert instance.reviewer == REVIEWER
        assert instance.review_time == datetime(2025, 3, 1, 9, 30, 0, 123456, tzinfo=UTC)


def test_review_edits_are_imported(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    proposals = frame_proposals()
    polyp, ulcer, stenosis = (result_id(p.proposal_id) for p in proposals[:3])
    added = np.array([[60.0, 40.0], [90.0, 40.0], [90.0, 70.0], [60.0, 70.0]])

    def review(task: dict[str, Any], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if task["data"]["frame_index"] != 0:
            return results
        kept = [r for r in results if r["id"] != ulcer]  # dropped
        for r in kept:
            if r["id"] == stenosis:
                r["value"]["points"] = [[x + 2.0, y] for x, y in r["value"]["points"]]
        return kept + [
            {
                "id": stenosis,
                "type": "choices",
                "from_name": OPENING_SHAPE,
                "to_name": "image",
                "value": {"choices": ["slit-like"]},
            },
            {
                "id": polyp,
                "type": "choices",
                "from_name": NEEDS_REVIEW,
                "to_name": "image",
                "value": {"choices": [NEEDS_REVIEW_CHOICE]},
            },
            polygon_result("newregion1", InstanceClass.POLYP, added, WIDTH, HEIGHT),
        ]

    tasks = labelstudio_tasks(proposals, metadata, image_url)
    result = read_labelstudio_export(write_json(tmp_path / "export.json", simulated_export(tasks, review)), metadata)
    assert result.problems == []
    frame0 = {i.element.split()[-1]: i for i in result.instances if i.frame_index == 0}
    assert set(frame0) == {polyp, stenosis, "newregion1"}
    assert frame0[polyp].needs_review and frame0[polyp].proposal_id == proposals[0].proposal_id
    assert frame0[stenosis].proposal_id == proposals[2].proposal_id
    assert frame0[stenosis].opening_shape == "slit-like" and not frame0[stenosis].needs_review
    assert frame0[stenosis].polygon[:, 0].min() == pytest.approx(
        mask_polygon(disc(48, 50, 14, 10))[:, 0].min() + 2.0 * WIDTH / 100
    )
    assert frame0["newregion1"].proposal_id is None
    np.testing.assert_allclose(frame0["newregion1"].polygon, added)


def interop_with_frame(tmp_path: Path) -> Path:
    tasks = json.loads(INTEROP.read_text())
    for task in tasks:
        task["data"] |= {"recording_id": "coco-image", "frame_index": 0}
    return write_json(tmp_path / "data_polygons_with_frame.json", tasks)


def test_interop_export_is_rejected_element_by_element(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    result = read_labelstudio_export(INTEROP, metadata, lenient=True)
    assert result.instances == []
    [problem] = result.problems
    assert problem.file == str(INTEROP) and problem.element == "task 68501 result djbpw94CXj"
    assert "no recording_id and frame_index (data keys: image)" in problem.reason
    with pytest.raises(ImportFailed, match="task 68501 result djbpw94CXj"):
        read_labelstudio_export(INTEROP, metadata)

    path = interop_with_frame(tmp_path)
    other = {"coco-image": recording_metadata("coco-image", 640, 426)}
    [problem] = read_labelstudio_export(path, other, lenient=True).problems
    assert (problem.element, problem.frame_index) == ("task 68501 result djbpw94CXj", 0)
    assert "unknown label 'Airplane'" in problem.reason


def test_interop_polygon_converts_percent_to_pixels(tmp_path: Path) -> None:
    text = interop_with_frame(tmp_path).read_text().replace('"Airplane"', '"polyp"')
    path = write_json(tmp_path / "as_polyp.json", json.loads(text))
    result = read_labelstudio_export(path, {"coco-image": recording_metadata("coco-image", 640, 426)}, lenient=True)
    [instance] = result.instances
    assert instance.reviewer == "1" and instance.proposal_id is None
    assert instance.review_time == datetime(2023, 1, 31, 7, 40, 19, 861611, tzinfo=UTC)
    np.testing.assert_allclose(instance.polygon[0], [60 * 6.4, 19.55922865013774 * 4.26])
    assert result.problems == []


def test_malformed_json_names_the_file(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    real = INTEROP.read_bytes() if INTEROP.exists() else pytest.skip(f"{INTEROP} is not present")
    broken = {
        "truncated.json": real[: len(real) // 2],
        "latin-1.json": real.replace(b"polygonlabels", "polygonlabels\xe9".encode("latin-1"), 1),
        "deep.json": b"[" * 100_000 + b"]" * 100_000,
        "cvat.json": (INTEROP.parents[1] / "cvat" / "for_video_annotations.xml").read_bytes(),
    }
    for name, content in broken.items():
        (tmp_path / name).write_bytes(content)
    (tmp_path / "folder.json").mkdir()
    for lenient in (False, True):
        read = partial(read_labelstudio_export, metadata_by_recording=metadata, lenient=lenient)
        for name in broken:
            assert_unreadable(read, tmp_path / name, "malformed JSON")
        assert_unreadable(read, tmp_path / "folder.json", "cannot be read: [Errno 21] Is a directory")
    with pytest.raises(ImportFailed, match="expected a list of tasks, got dict"):
        read_labelstudio_export(write_json(tmp_path / "object.json", {"tasks": []}), metadata)


def bad_elements_export() -> list[dict[str, Any]]:
    def polygon(rid: str, points: list[list[float]], label: str = "polyp") -> dict[str, Any]:
        result = polygon_result(rid, InstanceClass.POLYP, np.array(points), WIDTH, HEIGHT)
        result["value"]["polygonlabels"] = [label]
        return result

    square = [[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]
    results = [
        polygon("good", square),
        polygon("twopoints", [[10.0, 10.0], [30.0, 30.0]]),
        polygon("bowtie", [[10.0, 10.0], [40.0, 40.0], [40.0, 10.0], [10.0, 40.0]]),
        polygon("outside", [[10.0, 10.0], [130.0, 10.0], [30.0, 30.0]]),
        polygon("airplane", square, label="Airplane"),
        {
            "id": "box",
            "type": "rectanglelabels",
            "from_name": "box",
            "to_name": "image",
            "value": {"x": 1, "y": 1, "width": 5, "height": 5, "rectanglelabels": ["polyp"]},
        },
        {
            "id": "brush",
            "type": "brushlabels",
            "from_name": "brush",
            "to_name": "image",
            "value": {"format": "rle", "rle": [0, 1], "brushlabels": ["polyp"]},
        },
        {
            "id": "good",
            "type": "choices",
            "from_name": OPENING_SHAPE,
            "to_name": "image",
            "value": {"choices": ["circular"]},
        },
    ]
    return [
        {
            "id": 42,
            "data": {"image": "x.png", "recording_id": RECORDING, "frame_index": 4},
            "annotations": [
                {
                    "id": 1,
                    "completed_by": 3,
                    "result": [],
                    "was_cancelled": False,
                    "updated_at": "2025-01-01T00:00:00Z",
                },
                {
                    "id": 2,
                    "completed_by": 5,
                    "result": results,
                    "was_cancelled": False,
                    "updated_at": "2025-01-02T00:00:00Z",
                },
                {"id": 3, "completed_by": 9, "result": [], "was_cancelled": True, "updated_at": "2025-01-03T00:00:00Z"},
            ],
        },
        {
            "id": 43,
            "data": {"image": "y.png", "recording_id": RECORDING, "frame_index": 5},
            "annotations": [{"id": 4, "completed_by": 3, "result": [], "was_cancelled": True}],
        },
    ]


def test_bad_elements_are_reported_and_valid_ones_kept(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    path = write_json(tmp_path / "bad.json", bad_elements_export())
    result = read_labelstudio_export(path, metadata, lenient=True)
    assert [i.element for i in result.instances] == ["task 42 result good", "task 42 result bowtie"]
    assert all(i.reviewer == "5" for i in result.instances)  # the latest submitted annotation
    problems = {p.element: p for p in result.problems}
    assert set(problems) == {
        f"task 42 result {r}"
        for r in ("twopoints", "bowtie", "outside", "airplane", "box", "brush", "good opening_shape")
    } | {"task 43"}
    assert all(p.file == str(path) for p in result.problems)
    assert all(p.frame_index == 4 for e, p in problems.items() if e.startswith("task 42"))
    assert "2 point(s)" in problems["task 42 result twopoints"].reason
    bowtie = problems["task 42 result bowtie"]
    assert bowtie.repaired and "self-intersecting" in bowtie.reason
    assert "(130, 10) lies outside the 96x72 image" in problems["task 42 result outside"].reason
    assert "unknown label 'Airplane'" in problems["task 42 result airplane"].reason
    assert "unsupported result type 'rectanglelabels'" in problems["task 42 result box"].reason
    assert "unsupported result type 'brushlabels'" in problems["task 42 result brush"].reason
    assert "stenosis only" in problems["task 42 result good opening_shape"].reason
    assert "frame not reviewed" in problems["task 43"].reason
    assert str(problems["task 42 result outside"]).startswith(f"{path}: frame 4 task 42 result outside: rejected")

    with pytest.raises(ImportFailed) as info:
        read_labelstudio_export(path, metadata)
    assert info.value.problems == result.rejected
    assert len(result.rejected) == len(result.problems) - 1  # the repaired bowtie is only reported
    for element in problems.keys() - {"task 42 result bowtie"}:
        assert element in str(info.value)


def test_unknown_recording_and_frame_are_rejected(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    tasks = labelstudio_tasks(frame_proposals()[:1], metadata, image_url)
    export = simulated_export(tasks) + simulated_export(tasks)
    export[0]["data"]["recording_id"] = "elsewhere"
    export[1]["data"]["frame_index"] = 10
    result = read_labelstudio_export(write_json(tmp_path / "e.json", export), metadata, lenient=True)
    assert result.instances == []
    assert "unknown recording 'elsewhere'" in result.problems[0].reason
    assert "frame_index 10 is not a frame of rec-ls (10 frames)" in result.problems[1].reason


def test_malformed_elements_never_crash(tmp_path: Path, metadata: dict[str, RecordingMetadata]) -> None:
    data = {"image": "x.png", "recording_id": RECORDING, "frame_index": "2"}

    def task(task_id: int, result: object, **annotation: object) -> dict[str, Any]:
        return {"id": task_id, "data": data, "annotations": [{"result": result, "completed_by": 1} | annotation]}

    export = [
        5,
        {"id": 2, "data": data, "annotations": "none"},
        task(3, "none"),
        task(4, [], updated_at="yesterday"),
        task(
            5,
            [
                {"id": "p", "type": "polygonlabels", "value": {"points": "abc", "polygonlabels": ["polyp"]}},
                {"id": "q", "type": "choices", "from_name": NEEDS_REVIEW, "value": {"choices": ["yes"]}},
                {"id": "r", "type": "polygonlabels", "value": None},
            ],
        ),
    ]
    result = read_labelstudio_export(write_json(tmp_path / "odd.json", export), metadata, lenient=True)
    assert result.instances == []
    assert [(p.element, p.frame_index) for p in result.problems] == [
        ("task #0", None),
        ("task 2", None),
        ("task 3", None),
        ("task 4", None),
        ("task 5 result p", 2),
        ("task 5 result q", 2),
        ("task 5 result r", 2),
    ]
    reasons = [p.reason for p in result.problems]
    assert reasons[:4] == [
        "task is not a JSON object",
        "annotations is not a list",
        "annotation result is not a list of objects",
        "annotation time 'yesterday' is not ISO 8601",
    ]
    assert reasons[4:] == [
        "points are not numbers",
        "choices 'needs_review' not attached to a polygon region",
        "result has no value object",
    ]
