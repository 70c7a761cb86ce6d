"""The audit on the tiny assembled dataset: a clean build passes (as the DVC stage), and every
tampering - an action, an event, a split, a raw byte, a transform, a point map, a table - is
caught with the episode named. A recording a lenient review import left out, with its reason,
passes; one missing without a reason is caught."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.audit import audit
from pipeline.audit.raw import raw_check
from pipeline.audit.report import write_report
from pipeline.cli import app
from pipeline.config import load_params
from pipeline.core.dataset_layout import open_dataset
from schemas.audit import AuditCheck
from schemas.augment import AugmentVariant
from schemas.pointmaps import PointMapIndex
from schemas.records import Event, ExcludedRecording, Record, RecordingMetadata
from schemas.split import SplitDecision
from schemas.tables import read_records, write_table
from schemas.vocab import EventType, MotionAction, Split
from tests.dataset_fixtures import dataset_copy
from tests.project_copy import run, set_params


@pytest.fixture(scope="module")
def params_file(dataset_project: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's params with one in-process worker: on the tiny dataset, faster than a pool."""
    params = yaml.safe_load((dataset_project / "params.yaml").read_text())
    params["executor"]["workers"] = 1
    path = tmp_path_factory.mktemp("audit-params") / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


@pytest.fixture
def copy(dataset_project: Path, tmp_path: Path) -> tuple[Path, Path]:
    """This test's own copy of the dataset and raw directories, to tamper with."""
    return dataset_copy(dataset_project, tmp_path)


def _audit_cli(dataset: Path, raw: Path, params_file: Path, out: Path):
    args = ["audit", str(dataset), "--raw", str(raw), "--out", str(out), "--params", str(params_file)]
    return CliRunner().invoke(app, args)


def _rewrite(path: Path, model: type[Record], change: Callable[[list], list]) -> None:
    """Tamper with a table the way a valid writer would (validated, sorted): only the audit's
    re-derivations can tell."""
    write_table(change(read_records(path, model)), model, path)


def _violations(out: Path) -> list[dict]:
    return json.loads((out / "violations.json").read_text())


def test_a_clean_build_passes_the_dvc_audit_stage(dataset_project: Path):
    output = run(["dvc", "repro", "audit"], dataset_project)
    assert "Running stage 'audit'" in output and "audit passed" in output
    audit_dir = dataset_project / "data/audit"
    summary = json.loads((audit_dir / "summary.json").read_text())
    decisions = read_records(dataset_project / "data/endocausal/tables/decisions.parquet", SplitDecision)
    assert summary["passed"] and summary["violations"]["total"] == 0 and summary["skipped_checks"] == 0
    assert summary["checked"]["decisions re-derived"] == len(decisions)
    assert summary["checked"]["raw files"] == 2 * 3
    assert _violations(audit_dir) == []
    report = (audit_dir / "report.html").read_text()
    assert "PASSED" in report and report.count("data:image/png;base64,") >= 3


def test_a_changed_action_is_caught_with_its_episode_and_step(copy, params_file, tmp_path):
    dataset, raw = copy
    path = dataset / "tables/decisions.parquet"
    decisions = read_records(path, SplitDecision)
    target = next(
        d
        for d in decisions
        if d.variant == "original" and not d.is_transition and d.step > 20 and d.action_source.value == "lumen"
    )
    new = MotionAction.LEFT if target.motion_action is not MotionAction.LEFT else MotionAction.RIGHT
    _rewrite(
        path,
        SplitDecision,
        lambda rows: [r.model_copy(update={"motion_action": new}) if r == target else r for r in rows],
    )

    result = _audit_cli(dataset, raw, params_file, tmp_path / "audit")
    assert result.exit_code == 1
    assert f"decisions episode {target.episode_id} step {target.step}" in result.output
    assert f'motion_action: expected "{target.motion_action}", found "{new}"' in result.output
    assert [(v["check"], v["episode"], v["step"], v["field"]) for v in _violations(tmp_path / "audit")] == [
        ("labels", target.episode_id, target.step, "motion_action")
    ]


@pytest.mark.parametrize("tamper", ["drop", "reorder"])
def test_a_dropped_or_reordered_event_is_caught_naming_the_episode(copy, params_file, tmp_path, tamper):
    dataset, raw = copy
    path = dataset / "tables/events.parquet"
    events = read_records(path, Event)
    entry = next(e for e in events if e.event_type is EventType.STENOSIS_ENTRY)
    usable = next(e for e in events if e.event_type is EventType.USABLE_VIEW and e.recording_id == entry.recording_id)
    if tamper == "drop":
        _rewrite(path, Event, lambda rows: [r for r in rows if r != entry])
        message = "missing required event(s): stenosis_entry"
    else:
        _rewrite(
            path,
            Event,
            lambda rows: [r.model_copy(update={"frame_index": usable.frame_index}) if r == entry else r for r in rows],
        )
        message = "out of order: stenosis_entry"

    result = _audit_cli(dataset, raw, params_file, tmp_path / "audit")
    assert result.exit_code == 1
    episode = f"{entry.recording_id}-original"
    assert f"[events] events episode {episode}: timeline" in result.output and message in result.output
    violations = _violations(tmp_path / "audit")
    assert {v["episode"] for v in violations if v["check"] == "events"} == {episode}
    assert {v["check"] for v in violations} <= {"events", "info"}, "the broken timeline is not relabelled"


def test_a_recording_moved_into_another_split_is_caught(copy, params_file, tmp_path):
    dataset, raw = copy
    path = dataset / "tables/decisions.parquet"
    recording = read_records(path, SplitDecision)[0].recording_id
    episode = f"{recording}-original"
    _rewrite(
        path,
        SplitDecision,
        lambda rows: [r.model_copy(update={"split": Split.VAL}) if r.episode_id == episode else r for r in rows],
    )

    result = _audit_cli(dataset, raw, params_file, tmp_path / "audit")
    assert result.exit_code == 1
    assert f"decisions episode {episode}" in result.output and "split: expected train, found val" in result.output
    leaks = [v for v in _violations(tmp_path / "audit") if v["expected"].startswith("each recording")]
    assert len(leaks) == 1 and episode in leaks[0]["found"] and f"recording {recording}" in leaks[0]["found"]


def test_a_flipped_byte_of_a_raw_video_is_caught(copy, params_file, tmp_path):
    dataset, raw = copy
    video = sorted(raw.glob("*/video.mp4"))[-1]
    data = bytearray(video.read_bytes())
    data[len(data) // 2] ^= 0xFF
    video.write_bytes(bytes(data))

    result = _audit_cli(dataset, raw, params_file, tmp_path / "audit")
    assert result.exit_code == 1
    episode = f"{video.parent.name}-original"
    assert f"[raw] manifest episode {episode} ({video}): sha256" in result.output
    assert [(v["check"], v["episode"], v["field"]) for v in _violations(tmp_path / "audit")] == [
        ("raw", episode, "sha256")
    ]


def test_a_changed_augmentation_transform_is_caught(copy, params_file, tmp_path):
    dataset, raw = copy
    path = dataset / "tables/augment_variants.parquet"
    variant = read_records(path, AugmentVariant)[0]
    _rewrite(
        path,
        AugmentVariant,
        lambda rows: [r.model_copy(update={"hflip": not r.hflip}) if r == variant else r for r in rows],
    )
    result = audit(dataset, raw, load_params(params_file))
    fields = {(v.check, v.table, v.episode, v.field) for v in result.violations}
    assert (AuditCheck.AUGMENT, "augment_variants", variant.episode_id, "hflip") in fields
    assert {v.episode for v in result.violations} == {variant.episode_id}


def test_point_map_scaling_and_masks_are_checked(copy, params_file, tmp_path):
    dataset, raw = copy
    views = read_records(dataset / "tables/pointmap_index.parquet", PointMapIndex)
    view = next(v for v, after in zip(views, views[1:]) if after.index_in_file == v.index_in_file + 1)
    path = dataset / "pointmaps" / view.file
    maps = np.load(path)
    maps[view.index_in_file, :3] *= 2
    maps[view.index_in_file + 1, 3, 0, 0] = 0.5
    np.save(path, maps)

    result = audit(dataset, raw, load_params(params_file))
    found = {(v.check, v.episode, v.row, v.field) for v in result.violations}
    assert (
        AuditCheck.POINTMAPS,
        view.episode_id,
        f"frame {view.frame_index}, view {view.index_in_file}",
        "scale",
    ) in found
    assert any(v.field == "M" and v.episode == view.episode_id for v in result.violations)


def test_a_missing_table_is_a_violation_and_its_checks_are_skipped(copy, params_file, tmp_path):
    dataset, raw = copy
    (dataset / "tables/proposals.parquet").unlink()
    result = audit(dataset, raw, load_params(params_file))
    assert [(v.check, v.table, v.found) for v in result.violations] == [(AuditCheck.SCHEMA, "proposals", "missing")]
    assert result.skipped == {AuditCheck.REVIEW: ("proposals",), AuditCheck.HULLS: ("proposals",)}
    assert not result.passed


def test_the_report_lists_every_violation_and_is_deterministic(copy, params_file, tmp_path):
    dataset, raw = copy
    path = dataset / "tables/decisions.parquet"
    _rewrite(
        path,
        SplitDecision,
        lambda rows: [r.model_copy(update={"needs_review": not r.needs_review}) for r in rows[:3]] + rows[3:],
    )
    result = audit(dataset, raw, load_params(params_file))
    first, second = (write_report(result, tmp_path / name, listed=2, dataset=dataset) for name in ("a", "b"))
    for name in ("report.html", "violations.json", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert len(_violations(tmp_path / "a")) == len(result.violations) == 3
    report = first.read_text()
    assert "FAILED: 3 violation(s)" in report and "... and 1 more in <code>violations.json</code>" in report
    assert result.violations[0].episode in report and second.name == "report.html"
    summary = json.loads((tmp_path / "a/summary.json").read_text())
    assert summary["violations"]["total"] == summary["violations"][result.violations[0].check] == 3
    assert not summary["passed"]


def test_the_report_goes_beside_the_audited_dataset_and_never_over_another_ones(copy, params_file, tmp_path):
    """Without --out the report is <dataset>.audit; a directory holding another dataset's audit is refused."""
    dataset, raw = copy
    runner = CliRunner()
    done = runner.invoke(app, ["audit", str(dataset), "--raw", str(raw), "--params", str(params_file)])
    assert done.exit_code == 0, done.output
    own = dataset.parent / f"{dataset.name}.audit"
    assert json.loads((own / "summary.json").read_text())["dataset"] == f"../{dataset.name}"
    other = tmp_path / "other"
    other.mkdir()
    before = (own / "summary.json").read_bytes()
    refused = runner.invoke(
        app, ["audit", str(other), "--raw", str(raw), "--params", str(params_file), "--out", str(own)]
    )
    assert refused.exit_code == 1 and f"holds the audit of {dataset.resolve()}" in refused.output
    assert (own / "summary.json").read_bytes() == before, "the other run's report is untouched"


@pytest.fixture(scope="module")
def left_out(dataset_project: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The project rebuilt from review_import on, leniently, with one recording's reviewed CVAT
    file truncated (in a review.dir of its own, as at the lab): (project, that recording)."""
    project = tmp_path_factory.mktemp("left-out") / "project"
    shutil.copytree(dataset_project, project, symlinks=True)
    reviewed = project / "data/reviewed/cvat"
    shutil.copytree(project / "data/annotations/cvat", reviewed)
    broken = sorted(reviewed.glob("*.xml"))[0]
    broken.write_bytes(broken.read_bytes()[: broken.stat().st_size // 2])
    set_params(project, review={"dir": "data/reviewed/cvat", "lenient": True}, augment={"variants": 1})
    run(["dvc", "repro", "assemble"], project)
    return project, broken.stem


def test_a_recording_left_out_with_its_reason_passes_and_one_left_out_without_is_caught(left_out, params_file):
    project, recording = left_out
    dataset, raw, file = project / "data/endocausal", project / "data/raw", f"data/reviewed/cvat/{recording}.xml"
    tables = dataset / "tables"
    kept = read_records(tables / "recordings.parquet", RecordingMetadata)
    assert len(kept) == 1 and kept[0].recording_id != recording
    for name in ("decisions", "episodes", "manifest", "frames", "proposals", "frames_index", "split_assignments"):
        ids = pq.read_table(tables / f"{name}.parquet", columns=["recording_id"]).column("recording_id").to_pylist()
        assert ids and recording not in ids, name
    assert not (dataset / "frames" / f"{recording}.npy").exists()
    [excluded] = read_records(tables / "excluded_recordings.parquet", ExcludedRecording)
    assert (excluded.recording_id, excluded.file) == (recording, file)
    assert excluded.reason.startswith("XML document: malformed XML: ")
    assert f"- `{recording}`: `{file}`: {excluded.reason}" in (dataset / "README.md").read_text()
    assert f"- {recording}: {file}: {excluded.reason}" in (project / "data/review/report.md").read_text()

    params = load_params(params_file)
    result = audit(dataset, raw, params)
    assert result.passed, "\n".join(map(str, result.violations))
    write_table([], ExcludedRecording, tables / "excluded_recordings.parquet")
    [missing] = raw_check(open_dataset(dataset, raw), params.executor).violations
    assert (missing.table, missing.episode, missing.row, missing.found) == (
        "recordings",
        f"{recording}-original",
        str(raw / recording),
        "missing",
    )
