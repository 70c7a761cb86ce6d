"""The zero-shot stage: the test recordings re-simulated and relabelled under a shift, trials under it, the table."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import pytest

from pipeline.config import load_params
from pipeline.evaluation.trials import TrialError, seen_trials
from pipeline.evaluation.zero_shot_table import PAPER_ROWS, zero_shot_table
from pipeline.phantom.recordings import recording_specs
from pipeline.stages.dataset_chain import simulated_dataset
from pipeline.stages.robot_trial import PolicySpec, sim_trials
from pipeline.stages.zero_shot import shifted_recordings, zero_shot
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import DomainShift, PolicyName, Split


def _params():
    p = load_params("params.yaml")
    return p.model_copy(
        update={
            "sample": p.sample.model_copy(update={"recordings": 2, "width": 96, "height": 80}),
            "labels": p.labels.model_copy(update={"tau_a": 12}),
            "runtime": p.runtime.model_copy(update={"max_decisions": 6}),
            "zero_shot": p.zero_shot.model_copy(update={"shifts": (DomainShift.DEFORMATION,), "max_decisions": 5}),
        }
    )


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A dataset of the two sample recordings, both in the test split."""
    params = _params()
    return simulated_dataset(recording_specs(params), params, tmp_path_factory.mktemp("base"), Split.TEST)


def test_the_stage_scores_the_shifted_recordings_and_trials(base, tmp_path):
    params = _params()
    out, table, metrics_path = tmp_path / "zero_shot", tmp_path / "table.md", tmp_path / "zero_shot.json"
    metrics = zero_shot(PolicySpec(PolicyName.FORWARD), base, out, table, metrics_path, params)

    assert json.loads(metrics_path.read_text()) == json.loads(json.dumps(metrics))
    row = metrics["shifts"]["deformation"]
    assert set(row["row"]) == {"semantic", "action", "esophag", "colon", "avg"}
    assert row["row"]["esophag"] == 0.0 and row["row"]["colon"] == 0.0, "forward never reports: no trial succeeds"
    assert row["decisions"] == 2 * 5, "the first zero_shot.max_decisions decisions of each test episode"
    predictions = [json.loads(line) for line in (out / "deformation/evaluation/predictions.jsonl").open()]
    assert {p["predicted_action"] for p in predictions} <= {"forward", "stop"}, "the forward policy, replayed"
    assert sorted(p.name for p in (out / "deformation/trials").glob("*.json")) == [
        "seen-colon-000.json",
        "seen-esophagus-000.json",
    ]
    grid = cv2.imread(str(out / "shifts.png"))
    assert grid.shape == (80, 2 * 96, 3), "the unshifted view and the deformed one"
    text = table.read_text()
    assert "Deformation (forward, simulated phantom)" in text and "Texture Shift (paper, StenoVLA-3D)" in text


def test_the_shifted_recordings_are_relabelled_from_the_shifted_scene(base, tmp_path):
    """Re-simulated under the view shift (another lens), the same recordings get their own labels:
    the same rules on the shifted scene's annotations, not the unshifted labels copied."""
    from pipeline.phantom.shifts import shifted_params

    params = _params()
    specs = shifted_recordings(base, params)
    assert [s.recording_id for s in specs] == ["sim-000-esophagus", "sim-001-colon"]
    shifted = simulated_dataset(specs[:1], shifted_params(params, DomainShift.VIEW), tmp_path / "view", Split.TEST)
    plain = read_records(base / "tables" / "decisions.parquet", SplitDecision, {"recording_id": "sim-000-esophagus"})
    moved = read_records(shifted / "tables" / "decisions.parquet", SplitDecision)
    assert moved and {d.recording_id for d in moved} == {"sim-000-esophagus"}
    assert [(d.frame_index, d.target_cx) for d in moved] != [(d.frame_index, d.target_cx) for d in plain]


def test_a_shifted_trial_is_the_trial_simulated_with_the_shifted_params(tmp_path):
    """The stage runs every shift's trials in one set; a trial carrying its shift runs exactly as
    the same trial under the shifted params, its files under OUT/<shift>/trials."""
    from pipeline.phantom.shifts import shifted_params

    params = _params()
    trial = seen_trials(params)[0]
    forward = PolicySpec(PolicyName.FORWARD)
    for folder in ("view/trials", "direct", "plain"):
        (tmp_path / folder).mkdir(parents=True)
    [carried] = sim_trials([replace(trial, shift=DomainShift.VIEW)], forward, params, tmp_path)
    [direct] = sim_trials([trial], forward, shifted_params(params, DomainShift.VIEW), tmp_path / "direct")
    [plain] = sim_trials([trial], forward, params, tmp_path / "plain")

    def log(folder: Path) -> dict:
        """The trial's log but its timings."""
        entry = json.loads((folder / f"{trial.trial_id}.json").read_text())
        decisions = [{k: v for k, v in d.items() if k != "policy_seconds"} for d in entry["decisions"]]
        return {**{k: v for k, v in entry.items() if k != "latency"}, "decisions": decisions}

    assert {k: v for k, v in carried.items() if not k.endswith("_s")} == {
        k: v for k, v in direct.items() if not k.endswith("_s")
    }
    assert log(tmp_path / "view/trials") == log(tmp_path / "direct")
    assert log(tmp_path / "plain")["decisions"] != log(tmp_path / "direct")["decisions"], "the shift changes the views"


def test_recordings_the_simulator_did_not_make_cannot_be_shifted(base):
    params = _params()
    one = params.model_copy(update={"sample": params.sample.model_copy(update={"recordings": 1})})
    with pytest.raises(TrialError, match="sim-001-colon are not the sample's simulated ones"):
        shifted_recordings(base, one)


def test_the_table_puts_each_shift_beside_the_paper():
    row = {"semantic": 50.0, "action": None, "esophag": 100.0, "colon": 0.0, "avg": 50.0}
    metrics = {
        "policy": "stenovla",
        "recipe": "scratch",
        "shifts": {"view": {"row": row, "decisions": 12, "trials_per_procedure": 2}},
    }
    lines = zero_shot_table(metrics).splitlines()
    assert (
        lines[2]
        == "| View Shift (stenovla, scratch recipe, simulated phantom) | 50.0 | -- | 100.0 | 0.0 | 50.0 | 12 | 2 |"
    )
    assert len([line for line in lines if "(paper, StenoVLA-3D)" in line]) == len(PAPER_ROWS) == len(DomainShift)
