"""The continuous-action baseline on the tiny assembled dataset: it fits, chooses its deadband,
round-trips through its checkpoint and is scored open loop by the evaluate stage."""

from __future__ import annotations

import json

import numpy as np
import torch

from pipeline.config import EvaluateParams
from pipeline.rules.continuous_action import nearest_actions
from pipeline.runtime.policy import Observation
from pipeline.stages.evaluate_continuous import evaluate_continuous_checkpoint
from pipeline.stages.train_continuous import train_continuous_stage
from schemas.vocab import LesionClass, MotionAction, ReconstructionState, Split
from tests.test_assemble import built
from training.config import ContinuousParams, PromptParams, TrainParams
from training.continuous import ContinuousPolicy, decision_inputs, is_continuous, train_continuous
from training.dataset import EndoCausalDataset

__all__ = ["built"]
PROMPT = PromptParams(image_size=(32, 64), history=2)
PARAMS = ContinuousParams(channels=(8, 16), epochs=4, batch_size=16)


def test_it_fits_the_training_commands_and_is_deterministic(built):
    root = built / "data/endocausal"
    runs = [train_continuous(root, PROMPT, PARAMS, seed=7) for _ in range(2)]
    losses = runs[0].metrics["epoch_mean"]["mse"]
    assert losses[-1] < losses[0], losses
    assert runs[0].metrics == runs[1].metrics
    for a, b in zip(runs[0].model.state_dict().values(), runs[1].model.state_dict().values()):
        assert torch.equal(a, b)
    # the tiny dataset has no validation split: tau is chosen on train, and said so
    assert runs[0].spec.tau_split is Split.TRAIN and runs[0].spec.tau in PARAMS.deadbands
    frames, targets, labels = decision_inputs(EndoCausalDataset(root, Split.TRAIN, history=PROMPT.history), PROMPT)
    assert frames.shape[1:] == (3 * (PROMPT.history + 1), *PROMPT.image_size) and frames.dtype == torch.uint8
    assert len(frames) == len(targets) == len(labels) == runs[0].metrics["decisions"]["train"]
    stop = [i for i, a in enumerate(labels) if a is MotionAction.STOP]
    assert not targets[stop].any(), "stop is the zero command"


def test_the_checkpoint_decides_as_the_trained_model_and_evaluates_open_loop(built, tmp_path):
    root = built / "data/endocausal"
    train = TrainParams(prompt=PROMPT, continuous=PARAMS, seed=3)
    metrics = train_continuous_stage(root, tmp_path / "model", tmp_path / "train.json", train)
    assert json.loads((tmp_path / "train.json").read_text()) == metrics
    assert is_continuous(tmp_path / "model")
    policy = ContinuousPolicy.from_checkpoint(tmp_path / "model")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (80, 96, 3), dtype=np.uint8) for _ in range(3)]
    observation = Observation(3, 8, frames[2], tuple(frames[:2]), "go", ReconstructionState.OFF, False, None)
    decision = policy.decide(observation)
    assert decision.report_probabilities == {c: 0.0 for c in LesionClass}, "no report heads"
    action = decision.text.removeprefix("<motion_action>").removesuffix("</motion_action>")
    assert MotionAction(action) in MotionAction

    name, scores = evaluate_continuous_checkpoint(
        tmp_path / "model", root, tmp_path / "eval", tmp_path / "eval.json", EvaluateParams(split=Split.TRAIN)
    )
    assert name == "continuous" and scores["semantic"] is None and scores["valid_output"] == 0.0
    assert 0.0 <= scores["action"] <= 100.0
    predictions = [json.loads(line) for line in (tmp_path / "eval/predictions.jsonl").read_text().splitlines()]
    assert len(predictions) == scores["decisions"]


def test_the_mapping_is_the_rule_applied_to_the_regressed_command(built, tmp_path):
    root = built / "data/endocausal"
    run = train_continuous(root, PROMPT, PARAMS, seed=7)
    frames, _, _ = decision_inputs(EndoCausalDataset(root, Split.TRAIN, history=PROMPT.history), PROMPT)
    run.model.eval()
    with torch.no_grad():
        commands = run.model(frames[:5]).numpy()
    expected = nearest_actions(commands, run.spec.tau)
    policy = ContinuousPolicy(run.model, run.spec)
    dataset = EndoCausalDataset(root, Split.TRAIN, history=PROMPT.history)
    stride = [d for d in dataset.decisions if not d.is_transition]
    decisions = sorted(stride, key=lambda d: (d.episode_id, d.frame_index))
    for d, action in zip(decisions[:5], expected):
        past = [dataset.frame(d, f) for f in dataset.history_frames(d)]
        observation = Observation(
            d.step,
            d.frame_index,
            dataset.frame(d, d.frame_index),
            tuple(past),
            "go",
            ReconstructionState.OFF,
            False,
            None,
        )
        assert policy.decide(observation).text == f"<motion_action>{action.value}</motion_action>"
