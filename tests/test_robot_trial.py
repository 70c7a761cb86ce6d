"""Robot trials: the trial protocol (seen and unseen phantoms), the five success criteria and
failure causes, the expert and the reference policies in the simulated closed loop, and the CLI stage."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import Params, load_params
from pipeline.evaluation.table_i import trial_table
from pipeline.evaluation.trials import (
    FailureCause,
    TrialSet,
    TrialSpec,
    judge_trial,
    seen_trials,
    trial_metrics,
    trial_specs,
    unseen_trials,
)
from pipeline.phantom.anatomy import build_anatomy
from pipeline.phantom.episode import RecordingSpec, entrance_pose
from pipeline.phantom.recordings import recording_specs
from pipeline.phantom.render import FIRST_POLYP, STENOSIS
from pipeline.rules.output_format import parse_output
from pipeline.rules.reasoning import SeenInstance, named_instances, reasoning_text
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.loop import DecisionRecord, EpisodeEnd, EpisodeResult
from pipeline.runtime.policy import Observation
from pipeline.runtime.reference import ForwardPolicy, RandomPolicy
from pipeline.runtime.sim_backend import FrameTruth
from pipeline.stages.robot_trial import PolicySpec, sim_trials, trial_groups
from schemas.vocab import (
    InstanceClass,
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    Organ,
    PolicyName,
    ReconstructionAction,
    ReconstructionState,
    SafetyConstraint,
    TargetSource,
)
from tests.project_copy import set_params
from tests.tiny_vla import build_tiny_vla, synthetic_episode, tiny_params
from training.checkpoint import save_checkpoint

N = NavigationState


def _with(params: Params, **robot_trial) -> Params:
    return params.model_copy(update={"robot_trial": params.robot_trial.model_copy(update=robot_trial)})


def test_seen_trials_run_on_the_sample_phantoms_with_their_own_motion_seeds():
    params = _with(load_params("params.yaml"), trials_per_procedure=6)
    recordings = recording_specs(params)
    specs = seen_trials(params)
    assert [s.trial_id for s in specs[:2]] == ["seen-esophagus-000", "seen-esophagus-001"]
    assert [s.phantom.organ for s in specs] == [Organ.ESOPHAGUS] * 6 + [Organ.COLON] * 6
    assert all(s.trial_set is TrialSet.SEEN for s in specs)
    for organ in (Organ.ESOPHAGUS, Organ.COLON):
        of_organ = [r for r in recordings if r.organ is organ]
        phantoms = [s.phantom for s in specs if s.phantom.organ is organ]
        assert phantoms == [of_organ[i % len(of_organ)] for i in range(6)], "the organ's recordings in turn"
    assert specs[0].phantom == specs[len(recordings) // 2].phantom, "a phantom is met again ..."
    assert len({s.motion_seed for s in specs}) == len(specs), "... with its own drift and noise"
    assert specs == seen_trials(params) and [s.motion_seed for s in seen_trials(_with(params, seed=1))] != [
        s.motion_seed for s in specs
    ]


def test_unseen_trials_run_on_phantoms_the_sample_never_used():
    params = _with(load_params("params.yaml"), unseen_trials_per_procedure=5)
    specs = unseen_trials(params)
    assert [s.phantom.organ for s in specs] == [Organ.ESOPHAGUS] * 5 + [Organ.COLON] * 5
    assert specs[0].trial_id == specs[0].phantom.recording_id == "unseen-esophagus-000"
    assert all(s.trial_set is TrialSet.UNSEEN for s in specs)
    assert {s.phantom.seed for s in specs}.isdisjoint(r.seed for r in recording_specs(params))
    assert len({s.phantom.seed for s in specs}) == len(specs) and specs == unseen_trials(params)
    assert [s.phantom.seed for s in unseen_trials(_with(params, seed=1))] != [s.phantom.seed for s in specs]
    n = params.robot_trial
    everything = trial_specs(params)
    assert [s.trial_set for s in everything] == [TrialSet.SEEN] * 2 * n.trials_per_procedure + [TrialSet.UNSEEN] * 10
    assert unseen_trials(_with(params, unseen_trials_per_procedure=0)) == []


@pytest.fixture(scope="module")
def anatomy():
    params = load_params("params.yaml")
    return build_anatomy(Organ.ESOPHAGUS, OpeningShape.CRESCENT, 1, 1, params.phantom, np.random.default_rng(3))


def _record(step: int, nav: NavigationState, named: list[InstanceClass], action=MotionAction.FORWARD):
    seen = [SeenInstance(c, 0, 0) for c in named if c is not InstanceClass.STENOSIS]
    target = (0.0, 0.0) if InstanceClass.STENOSIS in named else None
    text = reasoning_text(seen, TargetSource.STENOSIS, target, nav, SafetyConstraint.NONE, action, 320, 256, 0.15, 20)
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
    truth = [
        FrameTruth(4 * k, s, pixels, {i: float(n) for i, n in pixels.items()}, 5.0, False, contact and k == 1)
        for k, (_, s, pixels, _) in enumerate(plan)
    ]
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


def _summary(trial_set: str, organ: str, success: bool, cause: str | None, policy_s: float) -> dict:
    return {
        "set": trial_set,
        "organ": organ,
        "success": success,
        "primary_cause": cause,
        "policy_s": [policy_s],
        "geometry_s": [0.5 + policy_s] if success else [],
    }


def test_metrics_split_by_set_and_table_i_row():
    trials = [
        _summary("seen", "esophagus", True, None, 0.1),
        _summary("seen", "esophagus", False, "navigation", 0.3),
        _summary("seen", "colon", True, None, 0.2),
        _summary("seen", "colon", True, None, 0.2),
        _summary("unseen", "esophagus", False, "detection", 0.2),
        _summary("unseen", "colon", True, None, 0.2),
    ]
    m = trial_metrics(PolicyName.STENOVLA, trials, {"semantic": 95.2, "action": 83.4})
    assert m["seen"]["success"] == {"esophagus": 50.0, "colon": 100.0} and m["seen"]["trials_per_procedure"] == 2
    assert m["seen"]["failures"]["esophagus"] == {"detection": 0, "reasoning": 0, "navigation": 1, "reporting": 0}
    assert m["unseen"]["success"] == {"esophagus": 0.0, "colon": 100.0} and m["unseen"]["trials_per_procedure"] == 1
    assert m["unseen"]["failures"]["esophagus"]["detection"] == 1 and not m["unseen"]["failures"]["colon"]["detection"]
    assert m["table_i"] == {"semantic": 95.2, "action": 83.4, "esophag": 50.0, "colon": 100.0, "avg": 82.15}
    assert m["generalisation"] == {"esophag": 0.0, "colon": 100.0, "avg": 50.0}
    assert m["latency_s"]["policy"]["n"] == 6 and m["latency_s"]["geometry"]["n"] == 4
    expert = trial_metrics(PolicyName.EXPERT, trials, None)
    assert expert["table_i"]["avg"] == 75.0, "the mean of the metrics it has, as the paper's pi0.5 row"
    table = trial_table(expert)
    assert "| expert | -- | -- | 50.0 | 100.0 | 75.0 | 2 |" in table
    assert "| expert | 0.0 | 100.0 | 50.0 | 1 |" in table, "the generalisation row"
    assert "| seen | esophagus | 2 | 50.0 | 0 | 0 | 1 | 0 |" in table
    assert "| unseen | esophagus | 1 | 0.0 | 1 | 0 | 0 | 0 |" in table
    only_seen = trial_metrics(PolicyName.EXPERT, trials[:4], None)
    assert only_seen["generalisation"] == {"esophag": None, "colon": None, "avg": None}
    assert "| expert | -- | -- | -- | 0 |" in trial_table(only_seen)


def _observation(step: int) -> Observation:
    image = np.full((80, 96, 3), step % 256, np.uint8)
    return Observation(step, 4 * (step - 1), image, (), "go", ReconstructionState.OFF, False, None)


def _motions(policy, steps: int) -> list[MotionAction]:
    policy.reset()
    decisions = [policy.decide(_observation(k)) for k in range(1, steps + 1)]
    parsed = [parse_output(d.text) for d in decisions]
    for p, d in zip(parsed, decisions):
        assert p.valid, p.problems
        assert (p.navigation_state, p.safety_constraint) == (N.EXPLORE_LUMEN, SafetyConstraint.NONE)
        assert (p.opening_shape, p.reconstruction_action) == (
            OpeningShape.NOT_OBSERVABLE,
            ReconstructionAction.NO_CHANGE,
        )
        assert not named_instances(p.reasoning) and d.report_probabilities == {c: 0.0 for c in LesionClass}
    return [p.motion_action for p in parsed]


def test_the_forward_policy_advances_until_the_decision_budget():
    params = load_params("params.yaml")
    budget = params.runtime.max_decisions
    motions = _motions(ForwardPolicy(params), budget)
    assert motions == [MotionAction.FORWARD] * (budget - 1) + [MotionAction.STOP]


def test_the_random_policy_is_uniform_and_seeded_by_the_trial():
    params = load_params("params.yaml")
    policy = RandomPolicy(params, "seen-colon-000")
    motions = _motions(policy, 1100)
    assert motions == _motions(policy, 1100), "reset replays the trial"
    assert motions == _motions(RandomPolicy(params, "seen-colon-000"), 1100), "the same trial, the same moves"
    assert motions[:50] != _motions(RandomPolicy(params, "seen-colon-001"), 50)
    assert motions[:50] != _motions(RandomPolicy(_with(params, seed=1), "seen-colon-000"), 50)
    counts = {a: motions.count(a) for a in MotionAction}
    assert min(counts.values()) > 60 and max(counts.values()) < 140, counts


def _small(params: Params) -> Params:
    """The trial camera at 96 x 80: the same phantoms and rules, an eleventh of the pixels
    (tau_a, in pixels of the image, scaled with its width)."""
    return params.model_copy(
        update={
            "sample": params.sample.model_copy(update={"width": 96, "height": 80}),
            "labels": params.labels.model_copy(update={"tau_a": params.labels.tau_a * 96 / params.sample.width}),
        }
    )


def test_the_expert_succeeds_in_a_simulated_trial(tmp_path):
    params = _small(load_params("params.yaml"))
    phantom = RecordingSpec("unseen-esophagus-900", Organ.ESOPHAGUS, OpeningShape.ELLIPTICAL, 1, 1, seed=11)
    trial = TrialSpec("unseen-esophagus-900", TrialSet.UNSEEN, phantom, motion_seed=11)
    (summary,) = sim_trials([trial], PolicySpec(PolicyName.EXPERT), params, tmp_path)
    log = json.loads((tmp_path / "unseen-esophagus-900.json").read_text())
    assert summary["success"], log["failures"]
    assert summary["set"] == log["set"] == "unseen" and log["motion_seed"] == 11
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
    assert (tmp_path / "unseen-esophagus-900.mp4").stat().st_size > 10_000
    replay_dir = tmp_path / "replay"
    replay_dir.mkdir()
    short = params.model_copy(update={"runtime": params.runtime.model_copy(update={"max_decisions": 12})})
    sim_trials([trial], PolicySpec(PolicyName.EXPERT), short, replay_dir)
    replay = json.loads((replay_dir / "unseen-esophagus-900.json").read_text())
    assert _decisions(replay) == _decisions(log)[:12], "deterministic given the seed"


def _short(params: Params, decisions: int) -> Params:
    return params.model_copy(update={"runtime": params.runtime.model_copy(update={"max_decisions": decisions})})


@pytest.mark.parametrize("policy", [PolicyName.FORWARD, PolicyName.RANDOM])
def test_reference_policies_run_seen_trials_from_the_entrance_pose(tmp_path, policy):
    params = _short(_small(_with(load_params("params.yaml"), trials_per_procedure=5)), 6)
    seen = seen_trials(params)
    first, again = seen[0], seen[len(recording_specs(params)) // 2]
    assert first.phantom == again.phantom
    logs = []
    for trial in (first, first, again):
        out = tmp_path / f"run{len(logs)}"
        out.mkdir()
        (summary,) = sim_trials([trial], PolicySpec(policy), params, out)
        assert summary["set"] == "seen" and not summary["success"]
        logs.append(json.loads((out / f"{trial.trial_id}.json").read_text()))
    log = logs[0]
    assert log["phantom"]["recording_id"] == first.phantom.recording_id
    assert log["phantom"]["start"] == asdict(entrance_pose(first.phantom, params)), "the recording's entrance pose"
    assert log["end"] == "max_decisions" and len(log["decisions"]) == 6
    assert not any(d["problems"] for d in log["decisions"]) and log["primary_cause"] == "detection"
    assert _decisions(logs[1]) == _decisions(log), "deterministic"
    if policy is PolicyName.FORWARD:
        assert [d["executed_action"] for d in log["decisions"]] == ["forward"] * 5 + ["stop"]
        truth = [[d["truth"] for d in g["decisions"]] for g in (log, logs[2])]
        assert truth[0] != truth[1], "the same phantom and moves, another drift and noise"


def _decisions(log: dict) -> list[dict]:
    return [{k: v for k, v in d.items() if k != "policy_seconds"} for d in log["decisions"]]


@pytest.mark.slow
def test_robot_trial_cli_writes_logs_videos_table_and_metrics(tmp_path):
    """The demo's params with one unseen trial per procedure (the demo runs none)."""
    out, metrics, params = tmp_path / "expert", tmp_path / "metrics.json", tmp_path / "params.yaml"
    shutil.copy("params.yaml", params)
    set_params(tmp_path, robot_trial={"unseen_trials_per_procedure": 1})
    n = load_params(params).robot_trial
    assert n.unseen_trials_per_procedure == 1
    args = ["robot-trial", "--policy", "expert", "--backend", "sim", "--params", str(params)]
    done = CliRunner().invoke(app, [*args, "--out", str(out), "--metrics", str(metrics)])
    assert done.exit_code == 0, done.output
    m = json.loads(metrics.read_text())
    assert m["policy"] == "expert" and m["seen"]["trials_per_procedure"] == n.trials_per_procedure
    assert m["unseen"]["trials_per_procedure"] == n.unseen_trials_per_procedure
    assert m["seen"]["success"] == m["unseen"]["success"] == {"esophagus": 100.0, "colon": 100.0}
    assert len(list(out.glob("seen-*.json"))) == len(list(out.glob("seen-*.mp4"))) == 2 * n.trials_per_procedure
    assert len(list(out.glob("unseen-*.json"))) == 2 * n.unseen_trials_per_procedure
    assert "| expert |" in (out / "table.md").read_text()


def test_robot_trial_cli_refuses_what_cannot_run():
    done = CliRunner().invoke(app, ["robot-trial", "--policy", "expert", "--backend", "hardware"])
    assert done.exit_code == 1 and "simulator's ground truth" in done.output
    done = CliRunner().invoke(app, ["robot-trial", "--policy", "stenovla"])
    assert done.exit_code == 1 and "--checkpoint" in done.output


def test_stenovla_trials_in_lockstep_decide_as_they_do_one_at_a_time(tmp_path):
    """Two trials (one per organ) side by side, their decisions batched through the tiny
    StenoVLA-3D, give each trial the decisions it gets alone."""
    params = _short(_small(_with(load_params("params.yaml"), unseen_trials_per_procedure=1)), 5)
    decode = params.train.decode.model_copy(update={"max_new_tokens": 64})
    params = params.model_copy(update={"train": params.train.model_copy(update={"decode": decode})})
    model = build_tiny_vla(tmp_path / "vla", tiny_params(), [synthetic_episode("ep", 6, seed=1)])
    policy = PolicySpec(PolicyName.STENOVLA, save_checkpoint(model, tmp_path / "ckpt"))
    trials = [seen_trials(params)[0], unseen_trials(params)[-1]]
    assert [t.phantom.organ for t in trials] == [Organ.ESOPHAGUS, Organ.COLON]
    together, alone = tmp_path / "together", tmp_path / "alone"
    together.mkdir(), alone.mkdir()
    batched = sim_trials(trials, policy, params, together)
    single = [summary for trial in trials for summary in sim_trials([trial], policy, params, alone)]
    assert [s["trial_id"] for s in batched] == [s["trial_id"] for s in single] == [t.trial_id for t in trials]
    for trial in trials:
        logs = [json.loads((out / f"{trial.trial_id}.json").read_text()) for out in (together, alone)]
        assert len(logs[0]["decisions"]) == 5 and logs[0]["report"] == logs[1]["report"]
        for a, b in zip(*(_decisions(log) for log in logs)):
            pa, pb = a.pop("report_probabilities"), b.pop("report_probabilities")
            assert a == b, (trial.trial_id, a["step"])
            assert pa == pytest.approx(pb, abs=1e-5), "the batch's float rounding only"


@pytest.mark.parametrize(
    ("trials", "workers", "sizes"),
    [(72, 2, [12] * 6), (4, 2, [2, 2]), (36, 1, [12, 12, 12]), (5, 2, [3, 2]), (1, 2, [1])],
)
def test_lockstep_groups_are_equal_and_keep_every_worker_busy(trials, workers, sizes):
    """StenoVLA-3D's trials are dealt into equal lockstep groups (at most robot_trial.lockstep
    = 16), as many as a multiple of the workers; the expert's run one by one; order is kept."""
    params = load_params("params.yaml")
    params = params.model_copy(update={"executor": params.executor.model_copy(update={"workers": workers})})
    specs = list(range(trials))  # only their number and order matter to the grouping
    groups = trial_groups(specs, PolicySpec(PolicyName.STENOVLA, None), params)
    assert [len(g) for g in groups] == sizes
    assert [t for g in groups for t in g] == specs
    assert trial_groups(specs, PolicySpec(PolicyName.EXPERT, None), params) == [[t] for t in specs]
