"""Open-loop evaluation on a tiny assembled dataset, with policies whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.evaluation.open_loop import episode_decisions, evaluate_episode, evaluate_lockstep
from pipeline.evaluation.scores import scores
from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.runtime.policy import Observation, PolicyDecision
from pipeline.stages.evaluate import EvaluationError, evaluate, write_evaluation
from schemas.records import Episode
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import LesionClass, MotionAction, ReconstructionState, Split
from tests.test_assemble import built
from tests.tiny_vla import build_tiny_vla, synthetic_episode, tiny_params
from training.config import DecodeParams
from training.dataset import EndoCausalDataset
from training.policy import StenoVLAPolicy

__all__ = ["built"]
SPLIT = Split.TRAIN  # the tiny dataset's 2 recordings are both in train; the scorer only sees originals
HISTORY = 4  # previous decision frames each observation shows

_LABELS = ("navigation_state", "safety_constraint", "opening_shape", "motion_action", "reconstruction_action")


class LabelReplay:
    """Answers each decision with its annotated labels (a known-perfect policy for the scorer).

    The evaluation replays episodes in episode-id order, so each ``reset`` moves to the next one.
    """

    name = "label-replay"

    def __init__(self, root, wrong_action_every: int = 0) -> None:
        tables = root / "tables"
        decisions = read_records(tables / "decisions.parquet", SplitDecision, where={"split": SPLIT.value})
        self.labels: dict[str, dict[int, SplitDecision]] = {}
        for d in decisions:
            if d.variant == "original" and not d.is_transition:
                self.labels.setdefault(d.episode_id, {})[d.frame_index] = d
        self.order = sorted(self.labels)
        self.episodes = {e.episode_id: e for e in read_records(tables / "episodes.parquet", Episode)}
        self.wrong_action_every = wrong_action_every
        self.seen: list[tuple[Observation, SplitDecision]] = []
        self.current = -1

    def reset(self) -> None:
        self.current += 1
        self.count = 0

    def decide(self, observation: Observation) -> PolicyDecision:
        episode_id = self.order[self.current]
        d = self.labels[episode_id][observation.frame_index]
        self.seen.append((observation, d))
        self.count += 1
        fields = {name: getattr(d, name) for name in _LABELS}
        if self.wrong_action_every and self.count % self.wrong_action_every == 0:
            fields["motion_action"] = MotionAction.STOP if d.motion_action is not MotionAction.STOP else MotionAction.UP
        episode = self.episodes[episode_id]
        probabilities = {
            LesionClass.POLYP: float(episode.report_polyp_present),
            LesionClass.ULCER: float(episode.report_ulcer_present),
            LesionClass.STENOSIS: float(episode.report_stenosis_present),
        }
        return PolicyDecision(format_output(DecisionOutput(reasoning=d.reasoning, **fields)), probabilities)


def test_the_labels_score_full_marks_and_the_loop_is_causal(built):
    policy = LabelReplay(built / "data/endocausal")
    results = evaluate(policy, built / "data/endocausal", SPLIT, HISTORY)
    metrics = scores(results)
    assert metrics["action"] == metrics["reasoning"] == metrics["opening_shape"] == 100.0
    assert metrics["valid_output"] == 100.0 and metrics["episodes"] == len(policy.order)
    named = metrics["observation_target"]
    assert named["accuracy"] == 100.0 and set(named["per_target"].values()) == {100.0}
    assert sum(sum(row.values()) for row in named["confusion"].values()) == metrics["decisions"]
    assert all(row[t] == sum(row.values()) for t, row in named["confusion"].items()), "the diagonal holds them all"
    loader = EndoCausalDataset(built / "data/endocausal", SPLIT, history=HISTORY)
    for observation, d in policy.seen:
        # the executed state follows the parsed navigation states by the one rule, as the labels do
        assert observation.reconstruction_state is d.reconstruction_state_prev
        assert not observation.geometry_available or observation.reconstruction_state is ReconstructionState.ON
        # and the geometry rule on the decisions' clock gives the labels' (the loader's) maps, no later ones
        assert observation.geometry_available is d.geometry_available, (d.episode_id, d.step)
        if d.geometry_available:
            np.testing.assert_array_equal(observation.clip, loader.clip(d))
        assert all(h.shape == observation.image.shape for h in observation.history)
        assert len(observation.history) <= HISTORY
    steps = [d for _, d in policy.seen]
    forward = 100 * sum(d.motion_action is MotionAction.FORWARD for d in steps) / len(steps)
    assert metrics["baselines"]["always_forward_action"] == pytest.approx(forward, abs=0.01)
    assert 0 < metrics["baselines"]["majority_navigation_state"] <= 100
    assert metrics["report"] == 100.0 and metrics["report_per_class"] == {c.value: 100.0 for c in LesionClass}
    majority = metrics["baselines"]["majority_report_per_class"]
    assert set(majority) == {c.value for c in LesionClass} and all(50 <= v <= 100 for v in majority.values())


def test_wrong_actions_and_garbage_are_counted_wrong(built, tmp_path):
    results = evaluate(
        LabelReplay(built / "data/endocausal", wrong_action_every=2), built / "data/endocausal", SPLIT, HISTORY
    )
    metrics = scores(results)
    n = metrics["decisions"]
    assert metrics["action"] == pytest.approx(100 * (n - n // 2) / n, abs=0.01)

    class Garbage:
        name = "garbage"

        def reset(self) -> None: ...

        def decide(self, observation: Observation) -> PolicyDecision:
            return PolicyDecision("<motion_action>sideways", {c: 0.0 for c in LesionClass})

    assert scores(results, reasoning_trained=False)["semantic"] is None  # the paper's '--' without reasoning
    garbage = scores(evaluate(Garbage(), built / "data/endocausal", SPLIT, HISTORY))
    with pytest.raises(EvaluationError, match="test split has no recorded episode"):
        evaluate(Garbage(), built / "data/endocausal", Split.TEST, HISTORY)
    assert garbage["action"] == garbage["reasoning"] == garbage["valid_output"] == 0.0
    confusion = garbage["observation_target"]["confusion"]  # a text without the template names no target
    assert all(row["none"] == sum(row.values()) for row in confusion.values())
    none_right = confusion.get("none", {}).get("none", 0)
    assert garbage["observation_target"]["accuracy"] == pytest.approx(100 * none_right / n, abs=0.01)
    metrics_path = tmp_path / "metrics.json"
    written = write_evaluation(results, tmp_path / "eval", metrics_path)
    assert json.loads(metrics_path.read_text()) == written
    confusion = (tmp_path / "eval/confusion.csv").read_text().splitlines()
    assert confusion[0] == "actual,predicted" and len(confusion) == n + 1
    assert len((tmp_path / "eval/predictions.jsonl").read_text().splitlines()) == n


def test_lockstep_replay_batches_the_model_and_changes_no_result(built, tmp_path):
    """Episodes of unequal length replayed side by side through the tiny StenoVLA-3D, their
    decisions batched, give what each gives alone."""
    model = build_tiny_vla(tmp_path, tiny_params(), [synthetic_episode("ep", 6, seed=1)])
    policy = StenoVLAPolicy(model, DecodeParams(max_new_tokens=64))
    dataset = EndoCausalDataset(built / "data/endocausal", SPLIT, history=policy.history)
    episodes = [(episode_id, decisions[:n]) for (episode_id, decisions), n in zip(episode_decisions(dataset), (4, 2))]
    assert len(episodes) == 2
    alone = [evaluate_episode(policy, dataset, *episode) for episode in episodes]
    together = evaluate_lockstep(policy, dataset, episodes)
    for a, b in zip(alone, together):
        assert [s.parsed for s in a.steps] == [s.parsed for s in b.steps] and len(a.steps) in (4, 2)
        assert a.predicted_report == b.predicted_report and a.target_report == b.target_report
