"""Split assignment by recording (SPEC §3.14): stratified counts, determinism, leakage, the stage."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import Params, SplitParams, load_params
from pipeline.core.split import SplitError, SplitLeakageError, assign_splits, check_leakage
from pipeline.stages.split import split
from schemas.records import Decision, Intrinsics, RecordingMetadata, RecordingSource
from schemas.split import SplitAssignment, SplitDecision
from schemas.tables import read_records, write_table, write_table_by_group
from schemas.vocab import (
    ActionSource,
    MotionAction,
    NavigationState,
    OpeningShape,
    Organ,
    ReconstructionAction,
    ReconstructionState,
    SafetyConstraint,
    Split,
    TargetSource,
)

SEED = 20261212
FRACTIONS = SplitParams().fractions
PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _recordings(per_organ: int) -> dict[str, Organ]:
    return {f"sim-{i:03d}-{organ}": organ for organ in Organ for i in range(per_organ)}


def _by_organ(splits: dict[str, Split], recordings: dict[str, Organ]) -> dict[Organ, Counter[Split]]:
    return {organ: Counter(s for r, s in splits.items() if recordings[r] is organ) for organ in Organ}


def _metadata(recording_id: str, organ: Organ) -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=recording_id,
        organ=organ,
        fps=20,
        width=320,
        height=256,
        frame_count=40,
        intrinsics=Intrinsics(fx=100, fy=100, cx=160, cy=128),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
    )


def _decision(recording_id: str, step: int, variant: str = "original") -> Decision:
    return Decision(
        episode_id=f"{recording_id}-{variant}",
        recording_id=recording_id,
        variant=variant,
        step=step,
        frame_index=4 * (step - 1),
        is_transition=False,
        image_width=320,
        image_height=256,
        target_source=TargetSource.STENOSIS,
        target_cx=170.5,
        target_cy=100.25,
        motion_action=MotionAction.FORWARD,
        action_source=ActionSource.STENOSIS,
        navigation_state=NavigationState.PREPARE_STENOSIS_ENTRY,
        safety_constraint=SafetyConstraint.NONE,
        reconstruction_action=ReconstructionAction.ACTIVATE_3D if step == 1 else ReconstructionAction.NO_CHANGE,
        reconstruction_state_prev=ReconstructionState.OFF,
        reconstruction_state=ReconstructionState.ON,
        geometry_available=True,
        geometry_frames=[4 * (step - 1)],
        opening_shape=OpeningShape.SLIT_LIKE,
        reasoning=f"step {step} of {recording_id}",
        lesion_present_polyp=step == 2,
        lesion_present_ulcer=False,
        lesion_present_stenosis=True,
        write_polyp=step == 2,
        write_ulcer=False,
        write_stenosis=step == 1,
        needs_review=step == 2,
        rule_version="rules-test",
        params_hash="abc",
        source_annotation_ids=[f"{recording_id}/{step}/a", f"{recording_id}/{step}/b"],
    )


def _placed(recording_id: str, split_: Split, variant: str = "original") -> SplitDecision:
    return SplitDecision(**_decision(recording_id, 1, variant).model_dump(), split=split_)


def test_full_scale_is_exactly_320_40_40_and_stratified():
    recordings = _recordings(200)
    splits = assign_splits(recordings, SEED, FRACTIONS)
    assert Counter(splits.values()) == {Split.TRAIN: 320, Split.VAL: 40, Split.TEST: 40}
    expected = {Split.TRAIN: 160, Split.VAL: 20, Split.TEST: 20}
    assert _by_organ(splits, recordings) == {organ: expected for organ in Organ}
    assert list(splits) == sorted(recordings)


def test_deterministic_for_a_seed_and_different_for_another():
    recordings = _recordings(200)
    shuffled = dict(reversed(list(recordings.items())))
    assert assign_splits(recordings, SEED, FRACTIONS) == assign_splits(shuffled, SEED, FRACTIONS)
    other = assign_splits(recordings, SEED + 1, FRACTIONS)
    assert other != assign_splits(recordings, SEED, FRACTIONS)
    assert Counter(other.values()) == Counter(assign_splits(recordings, SEED, FRACTIONS).values())


def test_sample_sized_set_has_every_organ_in_train_and_non_empty_val_and_test():
    recordings = _recordings(4)
    by_organ = _by_organ(assign_splits(recordings, SEED, FRACTIONS), recordings)
    assert all(counts[Split.TRAIN] >= 1 for counts in by_organ.values())
    assert sum(by_organ.values(), Counter()) == {Split.TRAIN: 6, Split.VAL: 1, Split.TEST: 1}


@pytest.mark.parametrize(("esophagus", "colon"), [(1, 0), (1, 1), (2, 1), (3, 0), (2, 2), (5, 5), (7, 2), (13, 11)])
def test_tiny_sets_keep_each_organ_in_train_and_fill_val_and_test_when_possible(esophagus, colon):
    recordings = {f"e{i}": Organ.ESOPHAGUS for i in range(esophagus)} | {f"c{i}": Organ.COLON for i in range(colon)}
    splits = assign_splits(recordings, SEED, FRACTIONS)
    assert set(splits) == set(recordings)
    by_organ = _by_organ(splits, recordings)
    assert all(by_organ[organ][Split.TRAIN] >= 1 for organ in set(recordings.values()))
    organs = len(set(recordings.values()))
    if len(recordings) >= organs + 2:
        assert {s for s in splits.values()} == set(Split)


def test_zero_fraction_split_stays_empty():
    fractions = {Split.TRAIN: 0.9, Split.VAL: 0.1, Split.TEST: 0.0}
    assert Split.TEST not in assign_splits(_recordings(4), SEED, fractions).values()


@pytest.mark.parametrize(
    "fractions",
    [
        {Split.TRAIN: 0.8, Split.VAL: 0.2, Split.TEST: 0.1},
        {Split.TRAIN: 0.0, Split.VAL: 0.5, Split.TEST: 0.5},
        {Split.TRAIN: 0.9, Split.VAL: 0.1},
    ],
)
def test_bad_fractions_are_refused(fractions):
    with pytest.raises(SplitError, match="fractions"):
        assign_splits(_recordings(2), SEED, fractions)


def test_split_params_fractions_must_sum_to_one():
    assert SplitParams() == SplitParams(seed=SEED, train=0.8, val=0.1, test=0.1)
    with pytest.raises(ValidationError, match="sum to 1"):
        SplitParams(train=0.8, val=0.15, test=0.1)


def test_leakage_names_the_recording_its_episodes_and_variants():
    rows = [
        _placed("rec-a", Split.TRAIN),
        _placed("rec-a", Split.TEST, "flip_h"),
        _placed("rec-b", Split.VAL),
        _placed("rec-c", Split.TRAIN),
        _placed("rec-c", Split.TRAIN, "rot30"),
    ]
    with pytest.raises(SplitLeakageError) as caught:
        check_leakage(rows)
    message = str(caught.value)
    assert "1 recording(s)" in message
    assert "recording rec-a: train: rec-a-original (original); test: rec-a-flip_h (flip_h)" in message
    assert "rec-b" not in message and "rec-c" not in message
    check_leakage(rows[2:])


@pytest.fixture
def tables(tmp_path: Path) -> tuple[Path, Path, list[Decision]]:
    recordings = _recordings(4)
    write_table([_metadata(r, o) for r, o in recordings.items()], RecordingMetadata, tmp_path / "recordings.parquet")
    decisions = [_decision(r, step) for r in sorted(recordings) for step in (1, 2, 3)]
    write_table_by_group(
        ([d for d in decisions if d.recording_id == r] for r in sorted(recordings)),
        Decision,
        tmp_path / "decisions.parquet",
    )
    return tmp_path / "recordings.parquet", tmp_path / "decisions.parquet", decisions


@pytest.fixture(scope="module")
def params() -> Params:
    return load_params(PARAMS)


def test_stage_writes_assignments_and_every_decision_with_its_split(tmp_path, tables, params):
    recordings_table, decisions_table, decisions = tables
    summary = split(recordings_table, decisions_table, tmp_path / "split", params.split)
    assignments = read_records(tmp_path / "split/assignments.parquet", SplitAssignment)
    expected = assign_splits(_recordings(4), params.split.seed, params.split.fractions)
    assert {a.recording_id: a.split for a in assignments} == expected
    assert all(a.organ is _recordings(4)[a.recording_id] for a in assignments)
    written = read_records(tmp_path / "split/decisions.parquet", SplitDecision)
    assert [d.model_dump(exclude={"split"}) for d in written] == [d.model_dump() for d in decisions]
    assert all(d.split is expected[d.recording_id] for d in written)
    assert summary.recordings == {Split.TRAIN: 6, Split.VAL: 1, Split.TEST: 1}
    assert summary.decisions == {Split.TRAIN: 18, Split.VAL: 3, Split.TEST: 3}


def test_stage_refuses_decisions_of_unknown_recordings_and_writes_nothing(tmp_path, tables, params):
    _, decisions_table, _ = tables
    write_table([_metadata("sim-000-colon", Organ.COLON)], RecordingMetadata, tmp_path / "one.parquet")
    with pytest.raises(SplitError, match="not in .*one.parquet: sim-000-esophagus"):
        split(tmp_path / "one.parquet", decisions_table, tmp_path / "split", params.split)
    assert not (tmp_path / "split").exists()


def test_stage_fails_the_build_on_leakage_and_keeps_the_old_output(tmp_path, tables, params, monkeypatch):
    recordings_table, decisions_table, _ = tables
    split(recordings_table, decisions_table, tmp_path / "split", params.split)
    before = (tmp_path / "split/decisions.parquet").read_bytes()

    def leaky_write(groups, model, path):
        """Write as the stage does, but with the first decision moved to another split."""
        first, *rest = groups
        moved = Split.TEST if first[0].split is Split.TRAIN else Split.TRAIN
        return write_table_by_group([[first[0].model_copy(update={"split": moved}), *first[1:]], *rest], model, path)

    monkeypatch.setattr("pipeline.stages.split.write_table_by_group", leaky_write)
    with pytest.raises(SplitLeakageError, match="recording sim-000-colon: train: sim-000-colon-original"):
        split(recordings_table, decisions_table, tmp_path / "split", params.split)
    assert (tmp_path / "split/decisions.parquet").read_bytes() == before


def test_cli_split(tmp_path, tables):
    recordings_table, decisions_table, _ = tables
    args = ["split", "--recordings", str(recordings_table), "--decisions", str(decisions_table)]
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "split"), "--params", str(PARAMS)])
    assert result.exit_code == 0, result.output
    assert "split: train 6 recordings / 18 decisions, val 1 recordings / 3 decisions" in result.output
    assert (tmp_path / "split/assignments.parquet").is_file()
