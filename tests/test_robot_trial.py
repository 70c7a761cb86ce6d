"""Robot trials: trial draws, the five success criteria and failure causes, the expert in the
simulated closed loop, and the CLI stage."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import Params, load_params
from pipeline.evaluation.table_i import trial_table
from pipeline.evaluation.trials import FailureCause, judge_trial, trial_metrics, trial_specs
from pipeline.phantom.anatomy import build_anatomy
from pipeline.phantom.episode import RecordingSpec
from pipeline.phantom.render import FIRST_POLYP, STENOSIS
from pipeline.rules.reasoning import SeenInstance, reasoning_text
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.loop import DecisionRecord, EpisodeEnd, EpisodeResult
from pipeline.runtime.sim_backend import FrameTruth
from pipeline.stages.robot_trial import PolicySpec, _sim_trial
from schemas.vocab import (
    InstanceClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    Organ,
    PolicyName,
    ReconstructionState,
    SafetyConstraint,
    TargetSource,
)

N = NavigationState


def test_trial_draws_are_seeded_and_cover_both_procedures():
    params = load_params("params.yaml")
    specs = trial_specs(params)
    n = params.robot_trial.trials_per_procedure
    assert [s.organ for s in specs] == [Organ.ESOPHAGUS] * n + [Organ.COLON] * n
    assert specs == trial_specs(params) and len({s.seed for s in specs}) == len(specs)
    other = params.model_copy(update={"robot_trial": params.robot_trial.model_copy(update={"seed": 1})})
    assert [s.seed for s in trial_specs(other)] != [s.seed for s in specs]


@pytest.fixture(scope="module")
def anatomy():
    params = load_params("params.yaml")
    return build_anatomy(Organ.ESOPHAGUS, OpeningShape.CRESCENT, 1, 1, params.phantom, np.random.default_rng(3))


def _record(step: int, nav: NavigationState, named: list[InstanceClass], action=MotionAction.FORWARD):
    seen = [SeenInstance(c, 0, 0) for c in named if c is not InstanceClass.STENOSIS]
    target = (0.0, 0.0) if InstanceClass.STENOSIS in named else None
    text = reasoning_text(seen, TargetSource.STENOSIS, target, nav, SafetyConstraint.NONE, action, 320, 256, 0.15)
    return DecisionRecord(
        step,
        4 * (step - 1),
        text,
        (),
        text,
        nav,
        action,
        action,
        None,
        None,
        ReconstructionState.OFF,
        False,
        False,
        {},
        0.0,
    )


def _trial(anatomy, *, polyp_named=True, lost_view=False, stop_short=False, contact=False, report=None, end=None):
    """Five decisions: explore (a polyp in view), align, prepare, traverse, completed."""
    st = anatomy.stenosis
    P, S = InstanceClass.POLYP, InstanceClass.STENOSIS
    plan = [
        (N.EXPLORE_LUMEN, 40.0, {FIRST_POLYP: 300, STENOSIS: 50}, [P, S] if polyp_named else [S]),
        (N.ALIGN_STENOSIS, st.entry_mm - 30, {STENOSIS: 400}, [S]),
        (N.PREPARE_STENOSIS_ENTRY, st.entry_mm - 5, {} if lost_view else {STENOSIS: 900}, [S]),
        (N.TRAVERSE_STENOSIS, st.entry_mm + 5, {STENOSIS: 2000}, [S]),
        (N.COMPLETED, st.exit_mm + 2 if stop_short else st.normal_lumen_mm + 2, {1: 3000}, []),
    ]
    decisions = [_record(k + 1, nav, named) for k, (nav, _, _, named) in enumerate(plan)]
    truth = [FrameTruth(4 * k, s, pixels, 5.0, False, contact and k == 1) for k, (_, s, pixels, _) in enumerate(plan)]
    report = report or EpisodeReport(True, False, True, OpeningShape.CRESCENT)
    return EpisodeResult(decisions, 17, end or EpisodeEnd.COMPLETED, report, [], []), truth


def test_a_trial_meeting_the_five_criteria_succeeds(anatomy):
    verdict = judge_trial(*_trial(anatomy), anatomy, min_visible_px=100)
    assert verdict.success and verdict.primary_cause is None, verdict.failures
    assert verdict.truth == EpisodeReport(True, False, True, OpeningShape.CRESCENT), "the ulcer was never in view"
    assert all(verdict.as_dict()["criteria"].values())


@pytest.mark.parametrize(
    "change, criterion, cause",
    [
        ({"polyp_named": False}, "lesions_detected", FailureCause.DETECTION),
        ({"lost_view": True}, "stenosis_kept_in_view", FailureCause.NAVIGATION),
        ({"contact": True}, "no_polyp_contact", FailureCause.NAVIGATION),
        ({"stop_short": True}, "stop_in_normal_lumen", FailureCause.REASONING),
        ({"end": EpisodeEnd.MAX_DECISIONS}, "stop_in_normal_lumen", FailureCause.NAVIGATION),
        ({"end": EpisodeEnd.INVALID_OUTPUT}, "stop_in_normal_lumen", FailureCause.REASONING),
        ({"report": EpisodeReport(True, False, True, OpeningShape.CIRCULAR)}, "report_correct", FailureCause.REPORTING),
    ],
)
def test_each_criterion_fails_with_its_cause(anatomy, change, criterion, cause):
    verdict = judge_trial(*_trial(anatomy, **change), anatomy, min_visible_px=100)
    assert [(f.criterion, f.cause) for f in verdict.failures] == [(criterion, cause)]
    assert verdict.primary_cause is cause and not verdict.as_dict()["criteria"][criterion]


def test_the_primary_cause_follows_the_priority_order(anatomy):
    result, truth = _trial(anatomy, polyp_named=False, report=EpisodeReport(False, False, True, OpeningShape.CRESCENT))
    verdict = judge_trial(result, truth, anatomy, min_visible_px=100)
    assert {f.cause for f in verdict.failures} == {FailureCause.DETECTION, FailureCause.REPORTING}
    assert verdict.primary_cause is FailureCause.DETECTION
    small = judge_trial(*_trial(anatomy, polyp_named=False), anatomy, min_visible_px=301)
    assert small.primary_cause is FailureCause.REPORTING, "a polyp never seen 301 px large is not available"


def test_metrics_and_table_i_row():
    trials = [
        {"organ": "esophagus", "success": True, "primary_cause": None, "policy_s": [0.1], "geometry_s": [0.5]},
        {"organ": "esophagus", "success": False, "primary_cause": "navigation", "policy_s": [0.3], "geometry_s": []},
        {"organ": "colon", "success": True, "primary_cause": None, "policy_s": [0.2], "geometry_s": [0.7]},
        {"organ": "colon", "success": True, "primary_cause": None, "policy_s": [0.2], "geometry_s": []},
    ]
    m = trial_metrics(PolicyName.STENOVLA, trials, {"semantic": 95.2, "action": 83.4})
    assert m["success"] == {"esophagus": 50.0, "colon": 100.0}
    assert m["failures"]["esophagus"]["navigation"] == 1 and m["trials_per_procedure"] == 2
    assert m["table_i"] == {"semantic": 95.2, "action": 83.4, "esophag": 50.0, "colon": 100.0, "avg": 82.15}
    assert m["latency_s"]["geometry"] == {"mean": 0.6, "std": 0.1, "n": 2}
    expert = trial_metrics(PolicyName.EXPERT, trials, None)
    assert expert["table_i"]["avg"] == 75.0, "the mean of the metrics it has, as the paper's pi0.5 row"
    assert "| expert | -- | -- | 50.0 | 100.0 | 75.0 |" in trial_table(expert)


def _small(params: Params) -> Params:
    """The trial camera at 96 x 80: the same phantoms and rules, an eleventh of the pixels."""
    return params.model_copy(update={"sample": params.sample.model_copy(update={"width": 96, "height": 80})})


def test_the_expert_succeeds_in_a_simulated_trial(tmp_path):
    params = _small(load_params("params.yaml"))
    spec = RecordingSpec("trial-esophagus-900", Organ.ESOPHAGUS, OpeningShape.ELLIPTICAL, 1, 1, seed=11)
    summary = _sim_trial(spec, PolicySpec(PolicyName.EXPERT), params, tmp_path)
    log = json.loads((tmp_path / "trial-esophagus-900.json").read_text())
    assert summary["success"], log["failures"]
    assert log["end"] == "completed" and all(log["criteria"].values())
    states = [d["navigation_state"] for d in log["decisions"]]
    changes = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert changes == [
        "explore_lumen",
        "align_stenosis",
        "prepare_stenosis_entry",
        "traverse_stenosis",
        "confirm_stenosis_end",
        "completed",
    ]
    on = [d for d in log["decisions"] if d["reconstruction_state"] == "ON"]
    assert on and any(d["geometry_available"] for d in on), "the geometry worker's maps reached the policy"
    assert log["report"]["opening_shape"] == "elliptical" and log["report"]["stenosis"]
    assert log["report"] == log["truth_report"]
    assert {d["report_probabilities"]["stenosis"] for d in log["decisions"]} <= {0.0, 1.0}
    assert (tmp_path / "trial-esophagus-900.mp4").stat().st_size > 10_000
    replay_dir = tmp_path / "replay"
    replay_dir.mkdir()
    short = params.model_copy(update={"runtime": params.runtime.model_copy(update={"max_decisions": 12})})
    _sim_trial(spec, PolicySpec(PolicyName.EXPERT), short, replay_dir)
    replay = json.loads((replay_dir / "trial-esophagus-900.json").read_text())
    assert _decisions(replay) == _decisions(log)[:12], "deterministic given the seed"


def _decisions(log: dict) -> list[dict]:
    return [{k: v for k, v in d.items() if k != "policy_seconds"} for d in log["decisions"]]


@pytest.mark.slow
def test_robot_trial_cli_writes_logs_videos_table_and_metrics(tmp_path):
    out, metrics = tmp_path / "expert", tmp_path / "metrics.json"
    args = ["robot-trial", "--policy", "expert", "--backend", "sim", "--out", str(out), "--metrics", str(metrics)]
    done = CliRunner().invoke(app, args)
    assert done.exit_code == 0, done.output
    m = json.loads(metrics.read_text())
    n = load_params("params.yaml").robot_trial.trials_per_procedure
    assert m["policy"] == "expert" and m["trials_per_procedure"] == n
    assert m["success"] == {"esophagus": 100.0, "colon": 100.0}
    assert len(list(out.glob("trial-*.json"))) == len(list(out.glob("trial-*.mp4"))) == 2 * n
    assert "| expert |" in (out / "table.md").read_text()


def test_robot_trial_cli_refuses_what_cannot_run():
    done = CliRunner().invoke(app, ["robot-trial", "--policy", "expert", "--backend", "hardware"])
    assert done.exit_code == 1 and "simulator's ground truth" in done.output
    done = CliRunner().invoke(app, ["robot-trial", "--policy", "stenovla"])
    assert done.exit_code == 1 and "--checkpoint" in done.output
