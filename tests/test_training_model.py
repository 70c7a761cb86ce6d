"""StenoVLA-3D on the tiny Qwen3-VL: gradients, overfitting, checkpoint round trip, policy and latency."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.config import Params, load_params
from pipeline.rules.output_format import FIELDS, DecisionOutput, parse_output
from pipeline.rules.reasoning import SeenInstance, reasoning_text
from pipeline.runtime.policy import Observation
from schemas.vocab import (
    InstanceClass,
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    ReconstructionState,
    SafetyConstraint,
    TargetSource,
)
from tests.tiny_vla import INSTRUCTION, build_tiny_vla, episode_chunks, synthetic_episode, tiny_params
from training.checkpoint import BACKBONE, load_checkpoint, save_checkpoint
from training.chunks import ChunkBuilder, Part, flipped_state, interleaved_steps, state_flips
from training.config import DecodeParams, TokenWeightParams
from training.errors import TrainingError
from training.latency import bench_policy
from training.memory import MemoryState
from training.policy import StenoVLAPolicy
from training.prompting import IGNORE, target_tokens
from training.train import chunk_losses, optimiser_and_schedule, optimiser_step

EPISODES = [synthetic_episode("ep-a", 6, seed=1), synthetic_episode("ep-b", 6, seed=2, geometry_from=3)]
POS_WEIGHT = torch.tensor([5.0, 1.0, 5.0])
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    params = tiny_params()
    model = build_tiny_vla(tmp_path_factory.mktemp("vla"), params, EPISODES)
    return params, model


def _episode_losses(model, params, chunks) -> dict[str, float]:
    """Every loss summed over an episode's chunks, memory carried and detached between them."""
    totals: dict[str, float] = {}
    state = {0: MemoryState.zeros(1, params.heads.memory_dim)}
    for chunk in chunks:
        losses, state = chunk_losses(model, chunk, state, params.loss, POS_WEIGHT)
        state = {0: state[0].detach()}
        for name, value in losses.items():
            totals[name] = totals.get(name, 0.0) + value.item()
    return totals


def test_targets_are_masked_and_token_weighted(built):
    params, model = built
    chunk = episode_chunks(model, params, EPISODES[0], 3)[0]
    encoded = chunk.encoded
    tokenizer = model.processor.tokenizer
    for row in range(len(chunk.geometry)):
        n = int(encoded.prompt_lengths[row])
        assert (encoded.labels[row, :n] == IGNORE).all()
        target = encoded.labels[row][encoded.labels[row] != IGNORE]
        text = tokenizer.decode(target)
        assert text.endswith(tokenizer.eos_token) and [f"<{f}>" in text for f in FIELDS] == [True] * 6
        assert torch.equal(encoded.inputs["input_ids"][row, n : n + len(target)], target)
    weights = encoded.token_weights[2][encoded.labels[2] != IGNORE]
    heavy = encoded.labels[2][encoded.labels[2] != IGNORE][weights == 20.0]
    # a token straddling the tag boundary (">activate") counts as the value's
    assert tokenizer.decode(heavy).strip("<>/") == "activate_3d", "stage 2: activate/deactivate tokens weigh 20"
    motion = encoded.labels[2][encoded.labels[2] != IGNORE][weights == 3.0]
    assert tokenizer.decode(motion).strip("<>/") == "up_left"
    assert set(weights.tolist()) == {1.0, 3.0, 20.0}
    assert chunk.review.tolist() == [1.0, 0.5, 1.0], "needs-review samples weigh 0.5"


@pytest.mark.parametrize(
    ("seen", "clause"),
    [([SeenInstance(InstanceClass.POLYP, -60, -50)], "a polyp at the upper-left"), ([], "no polyp or ulcer in view")],
)
def test_the_reasonings_lesion_clauses_take_the_lesion_weight(built, seen, clause):
    _, model = built
    explore, forward, none = NavigationState.EXPLORE_LUMEN, MotionAction.FORWARD, SafetyConstraint.NONE
    reasoning = reasoning_text(seen, TargetSource.LUMEN, (40.0, 0.0), explore, none, forward, 320, 256, 0.15, 20)
    output = DecisionOutput(
        reasoning, explore, none, OpeningShape.NOT_OBSERVABLE, forward, ReconstructionAction.NO_CHANGE
    )
    target = target_tokens(model.processor, output, TokenWeightParams(lesion=4.0))
    heavy = model.processor.tokenizer.decode([i for i, w in zip(target.ids, target.weights) if w == 4.0])
    assert heavy.strip() == clause, "the lesion clauses, and no word of the target's clause"
    unweighted = target_tokens(model.processor, output, TokenWeightParams())
    assert unweighted.ids == target.ids and set(unweighted.weights) == {1.0}
    empty = target_tokens(model.processor, replace(output, reasoning=""), TokenWeightParams(lesion=4.0))
    assert set(empty.weights) == {1.0}, "an empty trace (the reasoning ablation) has no lesion clause"


ON, OFF = ReconstructionState.ON, ReconstructionState.OFF


@pytest.mark.parametrize(
    ("recorded", "state", "expected"),
    [
        (OFF, NavigationState.PREPARE_STENOSIS_ENTRY, (ON, ReconstructionAction.NO_CHANGE)),
        (ON, NavigationState.TRAVERSE_STENOSIS, (OFF, ReconstructionAction.ACTIVATE_3D)),
        (OFF, NavigationState.CONFIRM_STENOSIS_END, (ON, ReconstructionAction.DEACTIVATE_3D)),
        (ON, NavigationState.COMPLETED, (OFF, ReconstructionAction.NO_CHANGE)),
        (OFF, NavigationState.ALIGN_STENOSIS, (ON, ReconstructionAction.NO_CHANGE)),
    ],
)
def test_a_flipped_prompt_state_reads_the_command_against_it(recorded, state, expected):
    """SPEC rule 8 against the other executed state: a policy that is ON past the stenosis deactivates."""
    assert flipped_state(recorded, state) == expected


def test_state_flips_are_seeded_draws_over_stride_decisions():
    """One mask per draw, stride decisions only; share 0 draws nothing, so the stage trains as before."""
    from types import SimpleNamespace

    dataset = SimpleNamespace(decisions=[SimpleNamespace(is_transition=i % 5 == 4) for i in range(400)])
    generator = torch.Generator().manual_seed(3)
    assert state_flips(dataset, 0.0, 2, generator) == [] and torch.equal(
        generator.get_state(), torch.Generator().manual_seed(3).get_state()
    )
    masks = state_flips(dataset, 0.25, 2, generator)
    again = state_flips(dataset, 0.25, 2, torch.Generator().manual_seed(3))
    assert len(masks) == 2 and all(torch.equal(a, b) for a, b in zip(masks, again)), "seeded"
    assert not any(m[4::5].any() for m in masks), "transition samples keep their recorded state"
    assert all(0.15 < m.float().mean() < 0.3 for m in masks) and not torch.equal(*masks)


def test_a_flipped_decision_shows_the_other_state_and_its_command(built):
    """Stage 2 with ``state_flip``: the flipped row's prompt and command target change, the others do not."""
    params, model = built
    builder = ChunkBuilder(
        model.processor, model.spec.prompt, True, params.stage2.token_weights, params.loss.review, model.spec.ablation
    )
    samples = EPISODES[0][:3]
    plain = builder.batch([Part(0, samples, [False] * 3, False)]).encoded
    flipped = builder.batch([Part(0, samples, [False] * 3, False, [False, False, True])]).encoded
    tokenizer = model.processor.tokenizer

    def row(encoded, i: int) -> tuple[str, str]:
        n, ids = int(encoded.prompt_lengths[i]), encoded.inputs["input_ids"][i]
        return tokenizer.decode(ids[:n]), tokenizer.decode(encoded.labels[i][encoded.labels[i] != IGNORE])

    assert [row(plain, i) for i in (0, 1)] == [row(flipped, i) for i in (0, 1)]
    (prompt, target), (prompt_flipped, target_flipped) = row(plain, 2), row(flipped, 2)
    assert "Reconstruction state: OFF" in prompt and "Reconstruction state: ON" in prompt_flipped
    assert "<reconstruction_action>activate_3d<" in target, "the recorded OFF -> ON decision"
    assert "<reconstruction_action>no_change<" in target_flipped, "already ON in the flipped prompt"
    assert target.replace("activate_3d", "no_change") == target_flipped, "every other field as recorded"


def test_only_lora_and_new_modules_get_gradients(built):
    params, model = built
    model.train()
    chunk = episode_chunks(model, params, EPISODES[0], 6)[0]
    model.zero_grad()
    losses, _ = chunk_losses(model, chunk, {0: MemoryState.zeros(1, 512)}, params.loss, POS_WEIGHT)
    assert set(losses) == {"lm", "lesion", "write", "shape", "report", "total"}
    losses["total"].backward()
    groups = model.parameter_groups()
    lora, other = groups["lora"], groups["other"]
    trainable = {id(p) for p in lora + other}
    assert not groups["backbone"], "the paper recipe: the backbone's own weights stay frozen"
    assert lora and all(p.requires_grad for p in lora + other)
    for name, p in model.named_parameters():
        if id(p) in trainable:
            assert p.grad is not None, name
        else:
            assert not p.requires_grad and p.grad is None, name
    assert all("lora_" in n and "language_model" in n for n, p in model.backbone.named_parameters() if p.requires_grad)
    assert any(p.grad.abs().sum() > 0 for n, p in model.backbone.named_parameters() if "lora_B" in n)
    assert all(p.grad.abs().sum() > 0 for p in other if p.ndim > 1), "every new weight matrix receives gradient"
    assert not any(p.requires_grad for p in model.encoder.parameters()), "f_psi is frozen"
    model.zero_grad()


def test_memory_losses_can_be_kept_off_the_backbone(built):
    """The scratch recipe's switch: the same losses, the backbone's gradient from the LM loss
    alone, and the memory's from every loss as before."""
    params, model = built
    model.train()
    chunk = episode_chunks(model, params, EPISODES[0], 6)[0]
    start = {0: MemoryState.zeros(1, params.heads.memory_dim)}
    lora = model.parameter_groups()["lora"]
    memory = list(model.memory.parameters())

    def gradients(loss_name: str, memory_trains_backbone: bool) -> tuple[dict[str, float], list[torch.Tensor]]:
        torch.manual_seed(0)  # the same dropout masks in every pass
        losses, _ = chunk_losses(model, chunk, start, params.loss, POS_WEIGHT, memory_trains_backbone)
        grads = torch.autograd.grad(losses[loss_name], lora + memory, allow_unused=True)
        zero = [torch.zeros_like(p) for p in lora + memory]
        return {k: v.item() for k, v in losses.items()}, [z if g is None else g for g, z in zip(grads, zero)]

    values_on, total_on = gradients("total", True)
    values_off, total_off = gradients("total", False)
    _, lm_only = gradients("lm", False)
    assert values_on == pytest.approx(values_off, abs=0), "the switch changes gradients, not values"
    n = len(lora)
    for off, lm in zip(total_off[:n], lm_only[:n]):
        assert torch.allclose(off, params.loss.lm * lm, atol=1e-7), "the backbone learns from the LM loss alone"
    assert any(not torch.allclose(on, off, atol=1e-7) for on, off in zip(total_on[:n], total_off[:n]))
    for on, off in zip(total_on[n:], total_off[n:]):
        assert torch.allclose(on, off, atol=1e-6), "the memory's own gradient is unchanged"


def _train(model, params, chunks, recipe, epochs) -> None:
    groups = model.parameter_groups()
    optimiser, schedule = optimiser_and_schedule(groups, recipe, 0.01, epochs * sum(map(len, chunks)), 1)
    trained = [p for group in groups.values() for p in group]
    model.train()
    for _ in range(epochs):
        for episode in chunks:
            state = {0: MemoryState.zeros(1, 512)}
            for chunk in episode:
                losses, state = chunk_losses(model, chunk, state, params.loss, POS_WEIGHT)
                optimiser_step(losses["total"], trained, optimiser, schedule, params.optimizer.grad_clip)
                state = {0: state[0].detach()}
    model.eval()


def _all_losses(model, params, chunks) -> list[dict[str, float]]:
    model.eval()
    with torch.no_grad():
        return [_episode_losses(model, params, c) for c in chunks]


def test_interleaved_steps_take_every_chunk_once_each_episode_in_order():
    episodes = [[[10 * e + c] for c in range(n)] for e, n in enumerate([3, 1, 4, 2, 2])]
    for open_episodes, per_step in ((1, 1), (3, 2), (4, 3), (8, 8)):
        steps = interleaved_steps(episodes, 2, open_episodes, per_step, torch.Generator().manual_seed(per_step))
        again = interleaved_steps(episodes, 2, open_episodes, per_step, torch.Generator().manual_seed(per_step))
        assert steps == again, "seeded"
        assert all(len(step) == len({key for key, _, _, _ in step}) <= per_step for step in steps)
        visits: dict[int, list[tuple[int, int, int, bool]]] = {}
        for number, step in enumerate(steps):
            for key, epoch, rows, end in step:
                visits.setdefault(key, []).append((number, epoch, rows[0], end))
        real = {key: seg for key, seg in visits.items() if seg[0][1] < 2}
        assert len(real) == 2 * len(episodes), "every episode once per epoch"
        for key, segments in visits.items():
            episode = segments[0][2] // 10
            chunks = [rows % 10 for _, _, rows, _ in segments]
            assert chunks == list(range(len(chunks))), "in order, from its first chunk"
            assert [n for n, _, _, _ in segments] == sorted({n for n, _, _, _ in segments}), "one chunk a step"
            ends = [end for _, _, _, end in segments]
            if key in real:
                assert len(chunks) == len(episodes[episode]) and ends == [False] * (len(ends) - 1) + [True]
            else:  # a spill-over visit: a prefix, cut where the stage ends
                assert ends == [c == len(episodes[episode]) - 1 for c in chunks]
        for epoch in (0, 1):
            assert sorted(s[0][2] // 10 for s in real.values() if s[0][1] == epoch) == list(range(len(episodes)))
        assert max(seg[-1][0] for seg in real.values()) == len(steps) - 1, "the stage ends with its last visit"
        under_way = max(
            len({key for key, seg in visits.items() if seg[0][0] <= n <= seg[-1][0]}) for n in range(len(steps))
        )
        assert under_way <= open_episodes
    assert interleaved_steps([], 2, 4, 2, torch.Generator()) == [], "no episode, no step"
    alone = interleaved_steps(episodes, 1, 1, 1, torch.Generator())
    assert [len(step) for step in alone] == [1] * 12, "one episode at a time, chunk after chunk"


def test_the_last_steps_mix_the_phases_of_an_episode():
    """Where in its episode each chunk of the stage's last tenth lies: spread as over the whole stage,
    not only the episodes' ends (what the steps held before the spill-over visits: 0.8 of the way)."""
    episodes = [[[100 * e + c] for c in range(40)] for e in range(60)]
    steps = interleaved_steps(episodes, 2, 16, 4, torch.Generator().manual_seed(0))
    position = [rows[0] % 100 / 39 for step in steps[-len(steps) // 10 :] for _, _, rows, _ in step]
    assert 0.4 < sum(position) / len(position) < 0.6
    assert sum(p < 0.25 for p in position) / len(position) > 0.15, "episode starts among the last steps"


def test_episodes_side_by_side_give_each_the_memory_and_losses_it_gets_alone(built):
    """Two episodes' chunks in one batch: each one's memory and the LM loss as when each episode
    is trained alone; the report loss averages the episodes that end."""
    params, model = built
    model.eval()  # dropout off: the same numbers both ways
    builder = ChunkBuilder(
        model.processor, model.spec.prompt, True, params.stage2.token_weights, params.loss.review, model.spec.ablation
    )
    a, b = EPISODES[0][:3], EPISODES[1][:2]
    start = {1: MemoryState.zeros(1, 512), 0: MemoryState.zeros(1, 512)}
    with torch.no_grad():
        start[1] = model.memory.step(torch.randn(1, 512), start[1]).state
        both = builder.batch([Part(1, a, [False] * 3, False), Part(0, b, [False] * 2, True)])
        losses, after = chunk_losses(model, both, start, params.loss, POS_WEIGHT)
        lm_a, alone_a = chunk_losses(model, builder(a, [False] * 3, False), {0: start[1]}, params.loss, POS_WEIGHT)
        lm_b, alone_b = chunk_losses(model, builder(b, [False] * 2, True), {}, params.loss, POS_WEIGHT)
    assert [s.rows for s in both.segments] == [range(0, 3), range(3, 5)]
    for mine, alone in ((after[1], alone_a[0]), (after[0], alone_b[0])):
        for field in ("h", "slots", "presence"):
            torch.testing.assert_close(getattr(mine, field), getattr(alone, field), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(losses["lm"], (3 * lm_a["lm"] + 2 * lm_b["lm"]) / 5, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(losses["report"], lm_b["report"], atol=1e-5, rtol=1e-5)
    model.train()


def test_a_few_steps_on_two_episodes_lower_every_loss(tmp_path):
    """The paper's recipe (LoRA on the frozen backbone) at raised rates: every loss goes down."""
    params = tiny_params()
    model = build_tiny_vla(tmp_path, params, EPISODES)
    chunks = [episode_chunks(model, params, episode, 3) for episode in EPISODES]
    recipe = params.recipes.paper.model_copy(update={"lr_lora": 3e-3, "lr_other": 1e-3})
    before = _all_losses(model, params, chunks)
    _train(model, params, chunks, recipe, 8)
    after = _all_losses(model, params, chunks)
    for name in ("lm", "lesion", "write", "report", "shape", "total"):
        assert sum(a[name] for a in after) < sum(b[name] for b in before), name


def test_the_scratch_recipe_overfits_two_episodes_and_its_checkpoint_holds_the_backbone(tmp_path):
    """Every weight of the random tiny backbone trained by the scratch recipe: the LM loss falls
    from ln(vocab) (a uniform guess) to a fraction of it; the checkpoint restores the trained backbone."""
    params = tiny_params()
    model = build_tiny_vla(tmp_path, params, EPISODES, backbone_trained=True)
    assert model.parameter_groups()["backbone"], "the backbone's own weights are trainable"
    chunks = [episode_chunks(model, params, episode, 3) for episode in EPISODES]
    uniform = math.log(model.causal_lm.config.text_config.vocab_size)
    before = _all_losses(model, params, chunks)
    rate = 1e-2  # the sample's 1e-3 over hundreds of steps; here 32 steps
    recipe = params.recipes.scratch.model_copy(
        update={"warmup_steps": 4, "lr_backbone": rate, "lr_lora": rate, "lr_other": rate}
    )
    _train(model, params, chunks, recipe, 8)
    after = _all_losses(model, params, chunks)
    lm_before, lm_after = (sum(e["lm"] for e in losses) / len(losses) for losses in (before, after))
    print(f"\nLM loss {lm_before:.3f} -> {lm_after:.3f} (ln vocab = {uniform:.3f})")
    assert lm_before > 0.8 * uniform and lm_after < 0.35 * uniform
    save_checkpoint(model, tmp_path / "ckpt", {"stage": 1})
    assert (tmp_path / "ckpt" / BACKBONE).is_file()
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert loaded.spec.recipe == "scratch" and loaded.spec.backbone_trained
    assert _all_losses(loaded, params, chunks) == after


def _observation(step: int, geometry: bool) -> Observation:
    rng = np.random.default_rng(step)
    frames = [rng.integers(0, 256, (40, 48, 3), dtype=np.uint8) for _ in range(2)]
    clip = rng.random((4, 16, 112, 112), dtype=np.float32) if geometry else None
    return Observation(
        step, 4 * (step - 1), frames[1], (frames[0],), INSTRUCTION, ReconstructionState.ON, geometry, clip
    )


def test_checkpoint_round_trip_gives_identical_outputs(built, tmp_path):
    params, model = built
    with torch.no_grad():
        for p in model.parameter_groups()["lora"]:
            p.add_(torch.randn_like(p) * 0.05)  # non-zero LoRA B, so the adapter matters
    save_checkpoint(model, tmp_path / "ckpt", {"stage": 1})
    loaded = load_checkpoint(tmp_path / "ckpt")
    chunk = episode_chunks(model, params, EPISODES[1], 6)[0]
    outputs = []
    for m in (model, loaded):
        m.eval()
        with torch.no_grad():
            z = m.geometry(chunk.clips, chunk.geometry)
            out = m.decision_pass(chunk.encoded, z, chunk.geometry)
            state = m.memory.step(out.features[:1], MemoryState.zeros(1, 512)).state
            outputs.append((out.lm_loss, out.features, out.residual, m.report(state), m.shape(z)))
    for a, b in zip(*outputs):
        assert torch.equal(a, b)
    decode = DecodeParams(max_new_tokens=8)
    texts = []
    for m in (model, loaded):
        policy = StenoVLAPolicy(m, decode, min_new_tokens=8)
        texts.append([policy.decide(_observation(k, k > 1)) for k in (1, 2)])
    assert texts[0] == texts[1]


def test_policy_memory_reset_and_report(built):
    _, model = built
    policy = StenoVLAPolicy(model, DecodeParams(max_new_tokens=4), min_new_tokens=4)
    first = policy.decide(_observation(1, False))
    assert set(first.report_probabilities) == set(LesionClass)
    assert all(0.0 <= p <= 1.0 for p in first.report_probabilities.values())
    assert policy.last_opening_shape_logits is None and policy.last_new_tokens == 4
    second = policy.decide(_observation(2, True))
    assert policy.last_opening_shape_logits is not None and policy.last_opening_shape_logits.shape == (5,)
    assert not torch.equal(policy.state.h, torch.zeros_like(policy.state.h))
    policy.reset()
    assert torch.equal(policy.state.presence, torch.zeros(1, 3))
    assert policy.decide(_observation(1, False)) == first, "after reset() an episode starts afresh"
    assert second != first


def test_latency_bench_times_both_cache_settings(built):
    params, model = built
    p: Params = load_params(ROOT / "params.yaml")
    p = p.model_copy(
        update={"train": p.train.model_copy(update={"latency": p.train.latency.model_copy(update={"decisions": 1})})}
    )
    policy = StenoVLAPolicy(model, DecodeParams(max_new_tokens=6))
    lines = bench_policy(policy, p, "tiny")
    assert len(lines) == 3 and "KV cache off" in lines[1] and "KV cache on" in lines[2]
    assert all("(6 new tokens, 1 decisions)" in line for line in lines[1:])


def test_from_checkpoint_uses_params(built, tmp_path):
    _, model = built
    save_checkpoint(model, tmp_path / "ckpt")
    p = load_params(ROOT / "params.yaml")
    policy = StenoVLAPolicy.from_checkpoint(tmp_path / "ckpt", p.train)
    assert policy.decode == p.train.decode and policy.history == 1 and policy.name == "stenovla3d"


def test_a_policy_from_a_checkpoint_decides_with_its_lora_merged(built, tmp_path):
    """from_checkpoint folds LoRA into the backbone (inference only): the same prompt pass up to
    float rounding and the same greedy text as the adapters applied layer by layer."""
    params, model = built
    with torch.no_grad():
        for p in model.parameter_groups()["lora"]:
            p.add_(torch.randn_like(p) * 0.05)
    save_checkpoint(model, tmp_path / "ckpt")
    unmerged = load_checkpoint(tmp_path / "ckpt").eval()
    policy = StenoVLAPolicy.from_checkpoint(tmp_path / "ckpt", params)
    merged = policy.model
    assert merged.merged and not unmerged.merged
    assert not any("lora_" in name for name, _ in merged.named_parameters())
    chunk = episode_chunks(model, params, EPISODES[1], 6)[0]
    with torch.no_grad():
        passes = [
            m.decision_pass(chunk.encoded, m.geometry(chunk.clips, chunk.geometry), chunk.geometry)
            for m in (unmerged, merged)
        ]
    torch.testing.assert_close(passes[0].lm_loss, passes[1].lm_loss, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(passes[0].features, passes[1].features, rtol=1e-4, atol=1e-5)
    reference = StenoVLAPolicy(unmerged, policy.decode)
    for k in (1, 2):
        assert policy.decide(_observation(k, k > 1)) == reference.decide(_observation(k, k > 1))
    with pytest.raises(TrainingError, match="merged"):
        save_checkpoint(merged, tmp_path / "again")


def test_seeded_training_steps_are_deterministic(tmp_path):
    params = tiny_params()
    runs = []
    for name in ("a", "b"):
        torch.manual_seed(params.seed)
        model = build_tiny_vla(tmp_path / name, params, EPISODES).train()
        groups = model.parameter_groups()
        optimiser = torch.optim.AdamW([{"params": groups["lora"], "lr": 1e-3}, {"params": groups["other"], "lr": 1e-3}])
        state = {0: MemoryState.zeros(1, 512)}
        for chunk in episode_chunks(model, params, EPISODES[1], 3):
            losses, state = chunk_losses(model, chunk, state, params.loss, POS_WEIGHT)
            optimiser.zero_grad()
            losses["total"].backward()
            optimiser.step()
            state = {0: state[0].detach()}
        runs.append([p.detach().clone() for p in groups["lora"] + groups["other"]])
    assert all(torch.equal(a, b) for a, b in zip(*runs))


def test_constrained_decoding_answers_well_formed_with_random_weights_and_the_cache_changes_nothing(built):
    """The untrained tiny model, greedy through generate(): free decoding gives no valid answer,
    constrained decoding a valid one within the budget, the same text with and without the KV cache."""
    _, model = built
    free = StenoVLAPolicy(model, DecodeParams(max_new_tokens=192, constrained=False)).decide(_observation(1, False))
    assert not parse_output(free.text).valid
    texts = []
    for use_cache in (False, True):
        policy = StenoVLAPolicy(model, DecodeParams(max_new_tokens=192, use_cache=use_cache))
        texts.append([policy.decide(_observation(k, k > 1)).text for k in (1, 2)])
        assert policy.last_new_tokens <= 192
    assert texts[0] == texts[1]
    for text in texts[0]:
        assert parse_output(text).valid, parse_output(text).problems
