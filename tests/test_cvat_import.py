"""CVAT 1.1 import: our own tasks round-trip; other tools' files and broken elements are
reported element by element, strictly or leniently."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import pytest

from annotator.cvat import (
    REVIEW_LABELS,
    CvatShape,
    CvatTag,
    CvatTrack,
    CvatVideoTask,
    proposal_review_task,
    write_cvat_video,
)
from annotator.cvat_import import read_cvat
from annotator.masks import polygon_mask
from annotator.review import ImportFailed
from schemas.vocab import EventType, InstanceClass, RecoveryKind, Termination
from tests.review_fixtures import (
    FRAMES,
    HEIGHT,
    WIDTH,
    assert_unreadable,
    box_mask,
    broken_copy,
    metadata,
    proposal,
)

INTEROP = Path(__file__).resolve().parents[2] / "shared" / "interop" / "cvat"
SQUARE = np.array([[10, 10], [30, 10], [30, 30], [10, 30]], float)


def _task(tracks=(), tags=()) -> CvatVideoTask:
    return CvatVideoTask(
        "rec-a", "video.mp4", FRAMES, WIDTH, HEIGHT, "alice", REVIEW_LABELS, tuple(tracks), tuple(tags)
    )


def _write(tmp_path, task) -> Path:
    path = tmp_path / "rec-a.xml"
    write_cvat_video(task, path)
    return path


def test_our_task_round_trips(tmp_path):
    track = CvatTrack(
        3,
        "stenosis",
        (
            CvatShape(1, SQUARE, False, {"opening_shape": "crescent"}),
            CvatShape(2, SQUARE + 2, False, {"opening_shape": "crescent", "needs_review": "true"}),
            CvatShape(3, SQUARE + 2, True),
        ),
    )
    tags = [
        CvatTag(0, "usable_view"),
        *(CvatTag(f, "recovery", {"kind": "wall_proximity"}) for f in (4, 5, 6)),
        CvatTag(8, "recovery", {"kind": "wall_proximity"}),
        CvatTag(9, "termination", {"outcome": "incomplete"}),
    ]
    result = read_cvat(_write(tmp_path, _task([track], tags)), metadata())
    assert [(i.frame_index, i.track_id, i.opening_shape.value, i.needs_review) for i in result.instances] == [
        (1, 3, "crescent", False),
        (2, 3, "crescent", True),
    ]
    np.testing.assert_allclose(result.instances[1].polygon, SQUARE + 2)
    assert result.instances[0].reviewer == "alice" and result.instances[0].instance_class is InstanceClass.STENOSIS
    events = sorted((e.event_type, e.frame_index, e.end_frame_index) for e in result.events)
    assert events == sorted(
        [
            (EventType.USABLE_VIEW, 0, None),
            (EventType.RECOVERY, 4, 6),
            (EventType.RECOVERY, 8, 8),
            (EventType.TERMINATION, 9, None),
        ]
    )
    assert {e.recovery_kind for e in result.events if e.recovery_kind} == {RecoveryKind.WALL_PROXIMITY}
    assert [e.termination for e in result.events if e.termination] == [Termination.INCOMPLETE]
    assert not result.problems


@pytest.mark.parametrize("as_masks", [False, True])
def test_proposal_task_keeps_the_link_and_the_mask(tmp_path, as_masks):
    mask = box_mask(8, 6, 40, 30)
    props = [proposal(mask, 2, 0), proposal(mask, 3, 0), proposal(box_mask(1, 1, 9, 9), 5, 1)]
    task = proposal_review_task(props, metadata(), as_masks=as_masks)
    result = read_cvat(_write(tmp_path, task), metadata())
    assert [i.proposal_id for i in result.instances] == [p.proposal_id for p in props]
    raster = polygon_mask(result.instances[0].polygon, HEIGHT, WIDTH)
    assert (raster & mask).sum() / (raster | mask).sum() > 0.9


def _problems(path: Path, **kwargs):
    with pytest.raises(ImportFailed) as failed:
        read_cvat(path, metadata(), **kwargs)
    return failed.value.problems, read_cvat(path, metadata(), lenient=True, **kwargs)


def test_broken_elements_are_named_and_quarantined(tmp_path):
    shapes = {
        "two_points": CvatShape(1, np.array([[1, 1], [5, 5]], float)),
        "bow_tie": CvatShape(2, np.array([[10, 10], [30, 30], [30, 10], [10, 30]], float)),
        "outside": CvatShape(3, SQUARE + [50, 0]),
        "past_end": CvatShape(FRAMES + 5, SQUARE),
        "good": CvatShape(4, SQUARE),
    }
    tracks = [CvatTrack(i, "polyp", (s,)) for i, s in enumerate(shapes.values())]
    tracks.append(CvatTrack(9, "tumour", (CvatShape(1, SQUARE),)))
    path = _write(tmp_path, _task(tracks, [CvatTag(2, "lunch_break")]))
    problems, lenient = _problems(path)
    text = [str(p) for p in problems]
    assert any("frame 1 track 0" in t and "2 point(s)" in t for t in text)
    assert any("frame 3 track 2" in t and "outside the 64x48 image" in t for t in text)
    assert any(f"frame {FRAMES + 5}" in t and "past the end of the video" in t for t in text)
    assert any("track 9 ('tumour')" in t and "unknown label" in t for t in text)
    assert any("lunch_break" in t and "unknown event label" in t for t in text)
    assert all(str(path) in t for t in text)
    assert not any("bow_tie" in t or "track 1" in t for t in text), "a repaired polygon is not a rejection"
    kept = {i.track_id for i in lenient.instances}
    assert kept == {1, 4}, "lenient keeps every valid element, including the repaired one"
    repaired = [p for p in lenient.problems if p.repaired]
    assert len(repaired) == 1 and "make_valid" in repaired[0].reason and repaired[0].frame_index == 2


def _bomb(real: bytes) -> bytes:
    """Billion laughs: ten nested entities, each ten of the one before."""
    entities = [b'<!ENTITY e0 "lol">'] + [f'<!ENTITY e{i} "{f"&e{i - 1};" * 10}">'.encode() for i in range(1, 10)]
    return (
        b'<?xml version="1.0"?><!DOCTYPE annotations ['
        + b"".join(entities)
        + b"]>"
        + real.replace(b"<name>v1</name>", b"<name>&e9;</name>").split(b"?>", 1)[1]
    )


UNREADABLE = {  # the real file broken the ways files break; what the error says
    "truncated": (lambda real: real[: len(real) // 2], "malformed XML: no element found"),
    "empty": (lambda real: b"", "malformed XML: no element found"),
    "not XML": (
        lambda real: (INTEROP.parent / "coco" / "instances_train.json").read_bytes(),
        "malformed XML: not well",
    ),
    "not UTF-8": (lambda real: real.replace(b"klhg", "kl\xe9hg".encode("latin-1")), "malformed XML: not well-formed"),
    "version 2.0": (lambda real: real.replace(b"<version>1.1", b"<version>2.0"), "not a CVAT 1.1 export"),
    "entity bomb": (_bomb, "malformed XML: limit on input amplification factor"),
    "external entity": (
        lambda real: real.replace(
            b"<annotations>", b'<!DOCTYPE a [<!ENTITY x SYSTEM "/etc/passwd">]><annotations>'
        ).replace(b"<name>v1</name>", b"<name>&x;</name>"),
        "malformed XML: undefined entity",
    ),
    "time not ISO 8601": (
        lambda real: real.replace(b"<dumped>", b"<dumped>yesterday "),
        "not a readable CVAT 1.1 export: <meta> time 'yesterday 2020",
    ),
    "frame not a number": (
        lambda real: real.replace(b'frame="10"', b'frame="ten"', 1),
        "not a readable CVAT 1.1 export: <box> frame='ten' is not an integer",
    ),
}


@pytest.mark.parametrize("kind", UNREADABLE)
@pytest.mark.parametrize("lenient", [False, True])
def test_an_unreadable_file_fails_naming_it_in_either_mode(tmp_path, kind, lenient):
    breaks, says = UNREADABLE[kind]
    path = broken_copy(INTEROP / "for_video_annotations.xml", breaks, tmp_path / "rec-a.xml")
    assert_unreadable(partial(read_cvat, recording=metadata(), lenient=lenient), path, says)


@pytest.mark.parametrize(
    "name", ["for_video_annotations.xml", "for_images_train.xml", "for_images_project_annotations.xml"]
)
def test_other_tools_files_import_or_are_rejected_with_reasons(name):
    path = INTEROP / name
    if not path.exists():
        pytest.skip(f"{path} is not present")
    label_map = {"II": "polyp", "klhg": "lumen", "label1": "polyp", "label2": "ulcer", "": "ulcer", "z U k": "lumen"}
    with pytest.raises(ImportFailed) as strict:
        read_cvat(path, label_map=label_map)
    result = read_cvat(path, lenient=True, label_map=label_map)
    assert result.rejected and all(p.reason for p in result.rejected)
    assert {p.reason.split(":")[0] for p in result.rejected} <= {
        "unsupported shape <box>",
        "unsupported shape <points>",
        "unsupported shape <polyline>",
        "unsupported shape <skeleton>",
        "unsupported shape <ellipse>",
    }
    assert len(strict.value.problems) == len(result.rejected)
    polygons = name != "for_video_annotations.xml"
    assert bool(result.instances) == polygons, "the files' polygons are imported"
    unmapped = read_cvat(path, lenient=True)
    assert all("unknown label" in p.reason for p in unmapped.rejected)


def test_a_track_id_used_twice_is_reported_and_its_second_track_left_out(tmp_path):
    first, second = CvatTrack(3, "polyp", (CvatShape(1, SQUARE),)), CvatTrack(3, "ulcer", (CvatShape(2, SQUARE),))
    path = _write(tmp_path, _task([first, second]))
    with pytest.raises(ImportFailed, match="track id 3 is used twice"):
        read_cvat(path, metadata())
    lenient = read_cvat(path, metadata(), lenient=True)
    assert [(i.track_id, i.instance_class) for i in lenient.instances] == [(3, InstanceClass.POLYP)]
    (problem,) = lenient.problems
    assert str(path) in str(problem) and "track 3 ('ulcer')" in str(problem)
