"""train.ablation: each switch removes its component, and the checkpoint rebuilds the ablated model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from pipeline.config import load_params
from pipeline.evaluation.trials import TrialError
from pipeline.rules.output_format import parse_output
from pipeline.runtime.policy import Observation
from pipeline.stages.robot_trial import policy_spec, training_notes
from schemas.vocab import OpeningShape, PolicyName, ReconstructionState
from tests.tiny_vla import INSTRUCTION, build_tiny_vla, episode_chunks, synthetic_episode, tiny_params
from training.checkpoint import save_checkpoint
from training.config import AblationParams, DecodeParams
from training.memory import MemoryState
from training.model import StenoVLA3D
from training.pointmap_encoder import PointMapEncoder
from training.policy import StenoVLAPolicy
from training.prompting import IGNORE
from training.spec import read_spec
from training.train import chunk_losses, train_stage

EPISODE = synthetic_episode("ep-a", 6, seed=1)
POS_WEIGHT = torch.tensor([5.0, 1.0, 5.0])
ROOT = Path(__file__).resolve().parents[1]
DECODE = DecodeParams(max_new_tokens=6)


@pytest.fixture(scope="module")
def full(tmp_path_factory) -> StenoVLA3D:
    return build_tiny_vla(tmp_path_factory.mktemp("vla"), tiny_params(), [EPISODE])


def ablated(full: StenoVLA3D, **switches: bool) -> StenoVLA3D:
    """The full model's backbone directory and f_psi with new LoRA and heads, ``switches`` off."""
    spec = full.spec.model_copy(update={"ablation": AblationParams(**switches)})
    torch.manual_seed(0)
    encoder = PointMapEncoder(spec.pointmap)
    encoder.load_state_dict(full.encoder.state_dict())
    return StenoVLA3D.build(spec, encoder)


def run_episode(model: StenoVLA3D) -> tuple[list[dict[str, torch.Tensor]], MemoryState]:
    """chunk_losses over the episode in chunks of 3 (backward each), memory carried and detached."""
    params = tiny_params()
    model.train()
    state = {0: MemoryState.zeros(1, params.heads.memory_dim)}
    every = []
    for chunk in episode_chunks(model, params, EPISODE, 3):
        losses, state = chunk_losses(model, chunk, state, params.loss, POS_WEIGHT)
        model.zero_grad()
        losses["total"].backward()
        every.append(losses)
        state = {0: state[0].detach()}
    return every, state[0]


def target_texts(model: StenoVLA3D) -> list[str]:
    chunk = episode_chunks(model, tiny_params(), EPISODE, 6)[0]
    labels = chunk.encoded.labels
    assert labels is not None
    tokenizer = model.processor.tokenizer
    return [tokenizer.decode(row[row != IGNORE], skip_special_tokens=True) for row in labels]


def observation(step: int, geometry: bool, clip_seed: int = 0) -> Observation:
    rng = np.random.default_rng(step)
    frames = [rng.integers(0, 256, (40, 48, 3), dtype=np.uint8) for _ in range(2)]
    clip = np.random.default_rng(clip_seed).random((4, 16, 112, 112), dtype=np.float32) if geometry else None
    return Observation(
        step, 4 * (step - 1), frames[1], (frames[0],), INSTRUCTION, ReconstructionState.ON, geometry, clip
    )


def test_params_default_to_the_full_model_and_the_train_stages_track_them():
    params = load_params(ROOT / "params.yaml")
    assert params.train.ablation == AblationParams()
    assert all(params.train.ablation.model_dump().values())
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    tracked = stages["train"]["do"]["params"]  # train@stage1 and train@stage2
    assert "train.ablation" in tracked or "train" in tracked


def test_full_model_keeps_every_module(full):
    assert set(full.new_modules()) == {"fusion", "memory", "report", "shape"}
    assert full.memory.gru is not None and full.memory.write is not None and full.memory.candidate is not None


def test_without_reasoning_the_target_trace_is_empty(full):
    model = ablated(full, reasoning=False)
    plain, kept = target_texts(model), target_texts(full)
    for text, reference in zip(plain, kept):
        parsed, expected = parse_output(text), parse_output(reference)
        assert text.startswith("<reasoning></reasoning>") and parsed.valid and parsed.reasoning == ""
        assert expected.reasoning and parsed.motion_action == expected.motion_action
        assert parsed.opening_shape == expected.opening_shape
    assert set(model.new_modules()) == set(full.new_modules())


def test_without_temporal_memory_h_stays_zero_and_there_is_no_gru(full):
    model = ablated(full, temporal_memory=False)
    assert model.memory.gru is None
    assert not any("gru" in name for name, _ in model.named_parameters())
    losses, state = run_episode(model)
    assert set(losses[0]) == {"lm", "lesion", "write", "shape", "total"} and "report" in losses[-1]
    assert torch.equal(state.h, torch.zeros_like(state.h))
    assert state.presence.abs().sum() > 0, "the slots still update, from [e; 0]"
    other = model.parameter_groups()["other"]
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in other if p.ndim > 1), "the last chunk's"
    policy = StenoVLAPolicy(model, DECODE, min_new_tokens=6)
    policy.decide(observation(1, False))
    policy.decide(observation(2, True))
    assert torch.equal(policy.state.h, torch.zeros(1, 512))


def test_without_persistent_memory_slots_and_presence_stay_zero(full):
    model = ablated(full, persistent_memory=False)
    assert model.memory.write is None and model.memory.candidate is None
    assert not any(".write." in n or ".candidate." in n for n, _ in model.named_parameters())
    losses, state = run_episode(model)
    assert all("write" not in step for step in losses) and "lesion" in losses[0] and "report" in losses[-1]
    assert torch.equal(state.slots, torch.zeros(1, 3, 512)) and torch.equal(state.presence, torch.zeros(1, 3))
    assert state.h.abs().sum() > 0
    report = state.report_input()
    assert report.shape == (1, 2051) and torch.equal(report[:, 512:], torch.zeros(1, 2051 - 512))
    policy = StenoVLAPolicy(model, DECODE, min_new_tokens=6)
    for k in (1, 2, 3):
        policy.decide(observation(k, k > 1))
        assert torch.equal(policy.state.presence, torch.zeros(1, 3))


def test_without_geometry_fusion_the_clip_is_never_used(full):
    model = ablated(full, geometry_fusion=False)
    assert model.fusion is None and model.shape is None and set(model.new_modules()) == {"memory", "report"}
    chunk = episode_chunks(model, tiny_params(), EPISODE, 6)[0]
    assert not chunk.geometry.any() and chunk.clips.numel() == 0
    assert all(parse_output(t).opening_shape is OpeningShape.NOT_OBSERVABLE for t in target_texts(model))
    prompts = model.processor.tokenizer.batch_decode(chunk.encoded.inputs["input_ids"])
    assert all("Geometry: unavailable" in p for p in prompts)
    losses, _ = run_episode(model)
    assert all("shape" not in step for step in losses) and "write" in losses[0]
    policy = StenoVLAPolicy(model, DECODE, min_new_tokens=6)
    answers = []
    for geometry, seed in ((True, 1), (True, 2), (False, 0)):
        policy.reset()
        answers.append([policy.decide(observation(k, geometry and k > 1, seed)) for k in (1, 2)])
        assert policy.last_opening_shape_logits is None
    assert answers[0] == answers[1] == answers[2]


def test_checkpoint_round_trip_keeps_the_switches(full, tmp_path):
    switches = {"reasoning": False, "temporal_memory": False, "persistent_memory": False, "geometry_fusion": False}
    model = ablated(full, **switches)
    save_checkpoint(model, tmp_path / "ckpt", {"stage": 1})
    assert read_spec(tmp_path / "ckpt").ablation == AblationParams(**switches)
    loaded = StenoVLAPolicy.from_checkpoint(tmp_path / "ckpt")
    assert loaded.model.spec == model.spec and set(loaded.model.new_modules()) == {"memory", "report"}
    assert loaded.model.memory.gru is None and loaded.model.memory.write is None
    policies = [StenoVLAPolicy(m.to("cpu"), DECODE, min_new_tokens=6) for m in (model, loaded.model)]
    answers = [[policy.decide(observation(k, k > 1)) for k in (1, 2)] for policy in policies]
    assert answers[0] == answers[1]
    with pytest.raises(ValueError, match="train.ablation"):
        train_stage(tiny_params(), 2, tmp_path, tmp_path / "out", tmp_path / "metrics", init=tmp_path / "ckpt")


def test_the_endovla_baseline_is_the_model_without_geometry_or_memory(full, tmp_path):
    """Table I's EndoVLA* row: the same backbone, frames and instruction, no geometry fusion and no
    memory; the trials refuse to score another model's checkpoint as it."""
    params = load_params(ROOT / "params.yaml")
    switches = params.train.endovla
    assert switches == AblationParams(temporal_memory=False, persistent_memory=False, geometry_fusion=False)
    model = ablated(full, **switches.model_dump())
    assert model.fusion is None and model.memory.gru is None and model.memory.write is None
    endovla = save_checkpoint(model, tmp_path / "endovla", {"stage": 2})
    stenovla = save_checkpoint(full, tmp_path / "stenovla", {"stage": 2})
    assert policy_spec(PolicyName.ENDOVLA, endovla, params).checkpoint == endovla
    with pytest.raises(TrialError, match=r"stenovla: trained with the switches .* train\.endovla"):
        policy_spec(PolicyName.ENDOVLA, stenovla, params)
    with pytest.raises(TrialError, match="--policy endovla needs --checkpoint"):
        policy_spec(PolicyName.ENDOVLA, tmp_path / "missing", params)
    assert policy_spec(PolicyName.STENOVLA, stenovla, params).checkpoint == stenovla
    full_notes = training_notes(policy_spec(PolicyName.STENOVLA, stenovla, params), params)
    assert full_notes["point_maps"] == params.pointmaps.backend
    assert full_notes["ablation"] == full.spec.ablation.model_dump()
    notes = training_notes(policy_spec(PolicyName.ENDOVLA, endovla, params), params)
    assert notes == {"recipe": model.spec.recipe, "ablation": switches.model_dump(), "point_maps": None}, "no geometry"
