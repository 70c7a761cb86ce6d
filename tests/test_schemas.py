"""Record models, derived Arrow schemas, validated Parquet tables and the JSON Schema export."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta, timezone
from enum import Enum
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from pipeline.cli import app
from schemas.arrow import arrow_schema
from schemas.export import EXPORTED_MODELS
from schemas.records import (
    RECORD_MODELS,
    SCHEMA_VERSION,
    Decision,
    Episode,
    Event,
    FrameRecord,
    Hull,
    InstanceAnnotation,
    Intrinsics,
    ManifestEntry,
    Proposal,
    Record,
    RecordingMetadata,
)
from schemas.tables import SchemaValidationError, read_records, read_table, write_table

INTRINSICS = Intrinsics(fx=150.0, fy=151.5, cx=160.0, cy=128.0)


def _decision(step: int, **changes: Any) -> Decision:
    fields: dict[str, Any] = dict(
        episode_id="r03-original",
        recording_id="r03",
        variant="original",
        step=step,
        frame_index=4 * (step - 1),
        is_transition=False,
        image_width=320,
        image_height=256,
        target_source="stenosis",
        target_cx=170.0,
        target_cy=120.5,
        motion_action="forward",
        action_source="stenosis",
        navigation_state="align_stenosis",
        safety_constraint="none",
        reconstruction_action="no_change",
        reconstruction_state_prev="OFF",
        reconstruction_state="OFF",
        geometry_available=True,
        geometry_frames=[0],
        opening_shape="slit-like",
        reasoning="Observation: ...",
        lesion_present_polyp=True,
        lesion_present_ulcer=False,
        lesion_present_stenosis=True,
        write_polyp=step == 1,
        write_ulcer=False,
        write_stenosis=False,
        needs_review=False,
        rule_version="1",
        params_hash="abc123",
        source_annotation_ids=[f"a{step}", "b"],
    )
    return Decision(**{**fields, **changes})


def _event(**changes: Any) -> Event:
    fields: dict[str, Any] = dict(
        event_id="e1", recording_id="r03", event_type="usable_view", frame_index=8, source="cvat-video-1.1"
    )
    return Event(**{**fields, **changes})


def _metadata(recording_id: str, organ: str, source: str, generator: str | None) -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=recording_id,
        organ=organ,
        fps=20,
        width=320,
        height=256,
        frame_count=520,
        intrinsics=INTRINSICS,
        source=source,
        device="phantom-simulator",
        generator=generator,
    )


def _frame(recording_id: str, index: int) -> FrameRecord:
    return FrameRecord(
        recording_id=recording_id,
        frame_index=index,
        timestamp_s=index / 20,
        action="forward",
        motor_yaw=0,
        motor_pitch=0,
        motor_axial_a=1,
        motor_axial_b=-1,
    )


def _annotations() -> list[InstanceAnnotation]:
    reviewed = InstanceAnnotation(
        annotation_id="a2",
        recording_id="r01",
        frame_index=3,
        instance_class="stenosis",
        track_id=1,
        polygon=[[1.0, 2.0], [30.5, 2.0], [15.0, 40.0]],
        opening_shape="circular",
        source="cvat-video-1.1",
        reviewer="ann01",
        review_time=datetime(2026, 1, 2, 3, 4, 5, 678000, UTC),
        review_status="edited",
        proposal_id="p7",
        iou_to_proposal=0.81,
        needs_review=True,
    )
    unreviewed = InstanceAnnotation(
        annotation_id="a1",
        recording_id="r01",
        frame_index=3,
        instance_class="polyp",
        track_id=0,
        polygon=[[0, 0], [5, 0], [5, 5], [0, 5]],
        source="cvat-video-1.1",
    )
    return [reviewed, unreviewed]


def _events() -> list[Event]:
    return [
        _event(event_id="e3", event_type="termination", frame_index=400, termination="complete"),
        _event(
            event_id="e2", event_type="recovery", frame_index=40, end_frame_index=52, recovery_kind="wall_proximity"
        ),
        _event(),
    ]


def _episodes() -> list[Episode]:
    fields: dict[str, Any] = dict(
        recording_id="r03",
        organ="colon",
        variant="original",
        frame_count=401,
        first_decision_frame=8,
        n_steps=99,
        termination="complete",
        opening_shape="crescent",
        report_polyp_present=True,
        report_ulcer_present=False,
        report_stenosis_present=True,
        needs_review=False,
    )
    return [
        Episode(episode_id="r03-original", events=_events(), **fields),
        Episode(episode_id="r03-hflip", events=[], **{**fields, "variant": "hflip"}),
    ]


def _proposals() -> list[Proposal]:
    fields = dict(
        recording_id="r03",
        instance_class="polyp",
        mask_rle="PPYo1",
        mask_height=48,
        mask_width=64,
        bbox=[1.0, 2.0, 3.0, 4.0],
        area=12,
        score=0.5,
        model_id="m",
        params_hash="abc",
    )
    return [
        Proposal(
            proposal_id="r03/sam3/t1/f4",
            frame_index=4,
            track_id=1,
            backend="sam3",
            checkpoint_sha256="0" * 64,
            prompt="polyp",
            **fields,
        ),
        Proposal(proposal_id="r03/classical/t0/f2", frame_index=2, track_id=0, backend="classical", **fields),
    ]


def _hulls() -> list[Hull]:
    fields: dict[str, Any] = dict(
        recording_id="r01",
        frame_index=3,
        track_id=0,
        hull=[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]],
        centroid_x=2.0,
        centroid_y=2.0,
        area=16.0,
        bbox=[0.0, 0.0, 4.0, 4.0],
        needs_review=False,
    )
    return [
        Hull(annotation_id="a2", instance_class="polyp", review_status="edited", **fields),
        Hull(annotation_id="a1", instance_class="stenosis", **{**fields, "needs_review": True}),
    ]


def _examples() -> dict[type[Record], list[Record]]:
    """Two or more valid records per model, Optional fields both set and unset, unsorted."""
    no_geometry = dict(geometry_available=False, geometry_frames=[], opening_shape="not observable")
    teleop = dict(target_source="teleop", action_source="teleop", target_cx=None, target_cy=None)
    return {
        Intrinsics: [INTRINSICS, Intrinsics(fx=1, fy=2, cx=3, cy=4)],
        RecordingMetadata: [
            _metadata("r02", "colon", "lab", None),
            _metadata("r01", "esophagus", "simulated", "s1"),
        ],
        ManifestEntry: [
            ManifestEntry(recording_id="r01", path=f"r01/{name}", kind=kind, size_bytes=size, sha256=f"{size:064x}")
            for name, kind, size in [("video.mp4", "video", 10), ("commands.csv", "commands", 20)]
        ],
        FrameRecord: [_frame(rid, index) for rid in ("r02", "r01") for index in (2, 0, 1)],
        InstanceAnnotation: _annotations(),
        Proposal: _proposals(),
        Event: _events(),
        Decision: [_decision(3), _decision(1), _decision(2, **teleop, **no_geometry)],
        Episode: _episodes(),
        Hull: _hulls(),
    }


def _sorted(model: type[Record], rows: list[Record]) -> list[Record]:
    """What write_table's order should be: SORT_KEY, enums in vocabulary order."""

    def key(row: Record) -> tuple[Any, ...]:
        values = (getattr(row, name) for name in model.SORT_KEY)
        return tuple(list(type(v)).index(v) if isinstance(v, Enum) else v for v in values)

    return sorted(rows, key=key)


def _replace_column(path: Path, name: str, values: pa.Array) -> None:
    table = pq.read_table(path)
    pq.write_table(table.set_column(table.schema.get_field_index(name), name, values), path)


def _decisions_file(tmp_path: Path) -> Path:
    path = tmp_path / "decisions.parquet"
    write_table([_decision(step) for step in range(1, 21)], Decision, path)
    return path


@pytest.mark.parametrize("model", RECORD_MODELS, ids=lambda m: m.SCHEMA_NAME)
def test_round_trip_through_parquet(model: type[Record], tmp_path: Path) -> None:
    rows = _examples()[model]
    write_table(rows, model, tmp_path / "t.parquet")
    assert read_records(tmp_path / "t.parquet", model) == _sorted(model, rows)
    assert read_table(tmp_path / "t.parquet", model).num_rows == len(rows)


def test_every_model_has_examples() -> None:
    assert set(_examples()) == set(RECORD_MODELS)


def test_events_sort_in_timeline_order(tmp_path: Path) -> None:
    rows = [
        _event(event_id="z", event_type="reconstruction_start"),
        _event(event_id="y", event_type="stenosis_confirmation"),
    ]
    write_table(rows, Event, tmp_path / "e.parquet")
    types = [event.event_type for event in read_records(tmp_path / "e.parquet", Event)]
    assert types == ["stenosis_confirmation", "reconstruction_start"]


def test_same_rows_give_identical_bytes(tmp_path: Path) -> None:
    rows = [_decision(step) for step in range(1, 60)]
    write_table(rows, Decision, tmp_path / "a.parquet")
    write_table(list(reversed(rows)), Decision, tmp_path / "b.parquet")
    write_table([row.model_dump() for row in rows], Decision, tmp_path / "c.parquet")
    first = (tmp_path / "a.parquet").read_bytes()
    assert first == (tmp_path / "b.parquet").read_bytes() == (tmp_path / "c.parquet").read_bytes()
    assert pq.read_metadata(tmp_path / "a.parquet").row_group(0).column(0).compression == "ZSTD"
    assert b"pandas" not in pq.read_schema(tmp_path / "a.parquet").metadata


def test_arrow_schema_derivation() -> None:
    annotation = arrow_schema(InstanceAnnotation)
    assert annotation.field("reviewer").nullable and annotation.field("reviewer").type == pa.string()
    assert not annotation.field("annotation_id").nullable
    assert annotation.field("track_id").type == pa.int64()
    assert annotation.field("needs_review").type == pa.bool_()
    iou = annotation.field("iou_to_proposal")
    assert iou.type == pa.float64() and iou.nullable
    assert annotation.field("review_time").type == pa.timestamp("us", tz="UTC")
    point = pa.list_(pa.field("item", pa.float64(), nullable=False))
    assert annotation.field("polygon").type.equals(pa.list_(pa.field("item", point, nullable=False)))

    metadata = arrow_schema(RecordingMetadata)
    intrinsics = pa.struct([pa.field(name, pa.float64(), nullable=False) for name in ("fx", "fy", "cx", "cy")])
    assert metadata.field("intrinsics").type == intrinsics
    assert metadata.field("organ").type == pa.string()
    assert metadata.metadata == {b"schema_name": b"RecordingMetadata", b"schema_version": SCHEMA_VERSION.encode()}

    events = arrow_schema(Episode).field("events").type
    assert pa.types.is_list(events) and events.value_type == pa.struct(list(arrow_schema(Event)))
    for model in RECORD_MODELS:
        assert arrow_schema(model).names == list(model.model_fields)


def test_wrong_enum_value_names_file_row_and_field(tmp_path: Path) -> None:
    path = _decisions_file(tmp_path)
    actions = pq.read_table(path)["motion_action"].to_pylist()
    actions[12] = "jump"
    _replace_column(path, "motion_action", pa.array(actions))
    with pytest.raises(SchemaValidationError) as info:
        read_table(path, Decision)
    assert str(info.value).startswith(
        f"{path}: row 12 (recording r03, episode r03-original, step 13, frame 48): field 'motion_action': "
        "Input should be 'up', 'down',"
    )
    assert "(got 'jump')" in str(info.value)


def test_cross_field_rule_broken_in_file_is_named(tmp_path: Path) -> None:
    path = _decisions_file(tmp_path)
    _replace_column(path, "lesion_present_polyp", pa.array([False] * 20))
    with pytest.raises(SchemaValidationError, match=r"row 0 \(recording r03, .*write_polyp requires"):
        read_records(path, Decision)


def test_missing_extra_and_mistyped_columns_are_named(tmp_path: Path) -> None:
    path = _decisions_file(tmp_path)
    _replace_column(path, "frame_index", pc.cast(pq.read_table(path)["frame_index"], pa.string()))
    table = pq.read_table(path).drop_columns(["reasoning"]).append_column("extra", pa.array([1] * 20))
    pq.write_table(table, path)
    with pytest.raises(SchemaValidationError) as info:
        read_table(path, Decision)
    message = str(info.value)
    assert message.startswith(f"{path}: schema does not match Decision {SCHEMA_VERSION}: ")
    assert "missing column 'reasoning' (string)" in message
    assert "column 'frame_index' has type string, expected int64" in message
    assert "extra column 'extra'" in message


def test_null_in_required_column_is_named(tmp_path: Path) -> None:
    path = tmp_path / "frames.parquet"
    rows = [_frame("r02", 0).model_dump(), {**_frame("r02", 1).model_dump(), "action": None}]
    pq.write_table(pa.Table.from_pylist(rows), path)  # inferred schema: every column nullable
    with pytest.raises(SchemaValidationError, match=r"row 1 \(recording r02, frame 1\): field 'action'"):
        read_table(path, FrameRecord)


def test_write_rejects_invalid_rows(tmp_path: Path) -> None:
    rows = [row.model_dump() for row in _examples()[FrameRecord]]
    rows[4]["motor_yaw"] = 2
    with pytest.raises(SchemaValidationError, match=r"row 4 \(recording r01, frame 0\): field 'motor_yaw'"):
        write_table(rows, FrameRecord, tmp_path / "f.parquet")
    assert not list(tmp_path.iterdir())


def test_unreadable_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "broken.parquet"
    path.write_bytes(b"not parquet")
    with pytest.raises(SchemaValidationError, match="broken.parquet: cannot read Parquet table"):
        read_table(path, Event)


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        (dict(event_type="recovery", end_frame_index=9), "recovery_kind is required"),
        (dict(event_type="recovery", recovery_kind="poor_visibility"), "end_frame_index is required"),
        (dict(event_type="recovery", recovery_kind="wall_proximity", end_frame_index=7), "must be >= frame"),
        (dict(recovery_kind="poor_visibility"), "recovery_kind is required for recovery events and only"),
        (dict(event_type="termination"), "termination is required"),
        (dict(termination="complete"), "termination is required for termination events and only"),
    ],
)
def test_event_cross_field_rules(changes: dict[str, Any], problem: str) -> None:
    with pytest.raises(ValidationError, match=problem):
        _event(**changes)


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        (dict(target_cy=None), "set together"),
        (dict(target_source="teleop", action_source="teleop"), "not for teleop"),
        (dict(target_source="lumen", action_source="lumen", target_cx=None, target_cy=None), "not for teleop"),
        (dict(target_source="lumen"), "names that source as target_source"),
        (dict(action_source="termination"), "action_source termination labels forward"),
        (dict(motion_action="backward", action_source="termination"), "action_source termination labels backward"),
        (dict(geometry_frames=[]), "geometry_frames are listed exactly when"),
        (dict(geometry_frames=[8, 4]), "distinct, in order and not after"),
        (dict(frame_index=4, geometry_frames=[8]), "distinct, in order and not after"),
        (dict(lesion_present_polyp=False), "write_polyp requires lesion_present_polyp"),
        (dict(write_ulcer=True), "write_ulcer requires lesion_present_ulcer"),
        (dict(geometry_available=False), "not observable' exactly when"),
        (dict(opening_shape="not observable"), "not observable' exactly when"),
        (dict(motion_action="jump"), "motion_action"),
        (dict(frame_index=-4), "frame_index"),
    ],
)
def test_decision_cross_field_rules(changes: dict[str, Any], problem: str) -> None:
    with pytest.raises(ValidationError, match=problem):
        _decision(1, **changes)


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        (dict(instance_class="polyp"), "only set on stenosis"),
        (dict(opening_shape="not observable"), "one of the five classes"),
        (dict(review_status="added"), "'added' has no proposal_id"),
        (dict(proposal_id=None, iou_to_proposal=None), "'edited' requires proposal_id"),
        (dict(review_status="added", proposal_id=None), "iou_to_proposal requires proposal_id"),
        (dict(review_time=datetime(2026, 1, 1)), "time zone"),
        (dict(polygon=[[0, 0], [1, 1]]), "at least 3"),
        (dict(polygon=[[0, 0], [1, 1], [2]]), "at least 2"),
        (dict(iou_to_proposal=1.5), "less than or equal to 1"),
        (dict(extra_field=1), "Extra inputs are not permitted"),
    ],
)
def test_annotation_rules(changes: dict[str, Any], problem: str) -> None:
    with pytest.raises(ValidationError, match=problem):
        InstanceAnnotation(**{**_annotations()[0].model_dump(), **changes})


def test_review_time_is_normalised_to_utc() -> None:
    local = datetime(2026, 1, 1, 5, tzinfo=timezone(timedelta(hours=5)))
    annotation = InstanceAnnotation(**{**_annotations()[0].model_dump(), "review_time": local})
    assert annotation.review_time == datetime(2026, 1, 1, tzinfo=UTC) and annotation.review_time.tzinfo is UTC


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        (dict(opening_shape="not observable"), "one of the five classes"),
        (dict(termination="incomplete"), "termination event e3 says complete"),
        (dict(events=[_event(recording_id="r04").model_dump()]), "belongs to recording r04"),
        (dict(first_decision_frame=401), "first_decision_frame must be < frame_count"),
    ],
)
def test_episode_rules(changes: dict[str, Any], problem: str) -> None:
    with pytest.raises(ValidationError, match=problem):
        Episode(**{**_episodes()[0].model_dump(), **changes})


@pytest.mark.parametrize("path", ["/abs/video.mp4", "../r01/video.mp4", "r01\\video.mp4", "r01//video.mp4"])
def test_manifest_path_is_relative_posix(path: str) -> None:
    with pytest.raises(ValidationError, match="relative posix path"):
        ManifestEntry(**{**_examples()[ManifestEntry][0].model_dump(), "path": path})


def test_schema_export_cli(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["schema", "export", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["schema", "export", str(tmp_path / "b")]).exit_code == 0

    index = json.loads((tmp_path / "a" / "index.json").read_text())
    expected = [
        {"name": m.SCHEMA_NAME, "version": m.SCHEMA_VERSION, "file": f"{m.SCHEMA_NAME}.schema.json"}
        for m in EXPORTED_MODELS
    ]
    assert index["schemas"] == sorted(expected, key=lambda entry: entry["name"])
    for model in EXPORTED_MODELS:
        schema = json.loads((tmp_path / "a" / f"{model.SCHEMA_NAME}.schema.json").read_text())
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert (schema["schema_name"], schema["schema_version"]) == (model.SCHEMA_NAME, model.SCHEMA_VERSION)
        assert schema["type"] == "object" and schema["additionalProperties"] is False
        assert set(schema["properties"]) == set(model.model_fields)
        assert set(schema["required"]) <= set(schema["properties"])
    assert "not observable" in (tmp_path / "a" / "Decision.schema.json").read_text()
    files = sorted(path.name for path in (tmp_path / "a").iterdir())
    assert files == sorted(["index.json", *(f"{model.SCHEMA_NAME}.schema.json" for model in EXPORTED_MODELS)])
    for name in files:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
