"""StenoVLA-3D's new modules against SPEC §4: shapes and the gate, residual and memory equations by hand."""

from __future__ import annotations

import math

import pytest
import torch
from transformers import Qwen3VLForConditionalGeneration

from training.config import PointMapEncoderParams, TrainParams
from training.fusion import GeometryFusion
from training.memory import LESIONS, LesionMemory, MemoryState, ReportNet
from training.pointmap_encoder import PointMapEncoder
from training.pointmap_pretrain import MaskedViewDecoder, hidden_views, masked_reconstruction_loss
from training.tiny_backbone import architecture_config, train_tokenizer


def _ln(xs: list[float], eps: float = 1e-5) -> list[float]:
    mean = sum(xs) / len(xs)
    var = sum((x - mean) ** 2 for x in xs) / len(xs)
    return [(x - mean) / math.sqrt(var + eps) for x in xs]


def _gelu(x: float) -> float:
    return 0.5 * x * (1 + math.erf(x / math.sqrt(2)))


def _sigmoid(x: float) -> float:
    return 1 / (1 + math.exp(-x))


def _matvec(w: torch.Tensor, b: torch.Tensor, xs: list[float]) -> list[float]:
    return [sum(wij * x for wij, x in zip(row, xs)) + bi for row, bi in zip(w.tolist(), b.tolist())]


def test_shapes_256_512_2051():
    params = TrainParams()
    encoder = PointMapEncoder(params.pointmap)
    z = encoder(torch.rand(2, 4, 16, 112, 112))
    assert z.shape == (2, 256)
    memory = LesionMemory(hidden=64, dim=params.heads.memory_dim, dropout=0.1)
    e = memory.feature(torch.rand(2, 64), torch.rand(2, 64))
    assert e.shape == (2, 512)
    step = memory.step(e, MemoryState.zeros(2, 512))
    assert step.state.h.shape == (2, 512) and step.state.slots.shape == (2, 3, 512)
    assert step.lesion_logits.shape == step.write_logits.shape == step.state.presence.shape == (2, 3)
    assert step.state.report_input().shape == (2, 2051)
    assert ReportNet(512, params.heads.report_hidden)(step.state).shape == (2, 3)
    fusion = GeometryFusion(256, 64)
    assert fusion(torch.rand(2, 7, 64), z, torch.ones(2)).shape == (2, 7, 64)


def test_gate_and_late_residual_by_hand():
    torch.manual_seed(0)
    fusion = GeometryFusion(geometry_dim=3, hidden=2)
    z, hidden = [1.0, 2.0, -0.5], [[0.3, -0.2], [1.5, 0.7], [-1.0, 0.1]]
    linear, gate = fusion.phi[1], fusion.gate
    q = [_gelu(v) for v in _matvec(linear.weight, linear.bias, _ln(z))]
    g = [_sigmoid(v) for v in _matvec(gate.weight, gate.bias, _ln(hidden[0] + q))]
    expected = [[h + gi * qi for h, gi, qi in zip(token, g, q)] for token in hidden]
    H, zt = torch.tensor([hidden]), torch.tensor([z])
    out = fusion(H, zt, torch.ones(1))
    assert torch.allclose(out[0], torch.tensor(expected), atol=1e-5)
    assert torch.equal(fusion(H, zt, torch.zeros(1)), H), "v_g = 0: the tokens are unchanged"


def test_memory_step_by_hand():
    torch.manual_seed(1)
    memory = LesionMemory(hidden=2, dim=2, dropout=0.0).eval()
    image_mean, last = [0.5, -1.0], [2.0, 0.25]
    proj = memory.project[1]
    e = [_gelu(v) for v in _matvec(proj.weight, proj.bias, _ln(image_mean + last))]
    et = memory.feature(torch.tensor([image_mean]), torch.tensor([last]))
    assert torch.allclose(et[0], torch.tensor(e), atol=1e-5)

    state = MemoryState(
        torch.tensor([[0.2, -0.4]]),
        torch.tensor([[[0.1, 0.2], [0.0, -0.3], [0.5, 0.5]]]),
        torch.tensor([[0.1, 0.9, 0.0]]),
    )
    step = memory.step(et, state)
    h = memory.gru(et, state.h)[0].tolist()  # the GRU itself is torch's
    eh = e + h
    d = _matvec(memory.lesion.weight, memory.lesion.bias, eh)
    for j in range(3):
        candidate = [math.tanh(v) for v in _matvec(memory.candidate[j].weight, memory.candidate[j].bias, eh)]
        s_prev, p_prev = state.slots[0, j].tolist(), state.presence[0, j].item()
        w = _matvec(memory.write[j].weight, memory.write[j].bias, eh + s_prev + [p_prev])[0]
        gamma = _sigmoid(d[j]) * _sigmoid(w)
        slot = [(1 - gamma) * s + gamma * c for s, c in zip(s_prev, candidate)]
        assert step.lesion_logits[0, j].item() == pytest.approx(d[j], abs=1e-5)
        assert step.write_logits[0, j].item() == pytest.approx(w, abs=1e-5)
        assert step.gamma[0, j].item() == pytest.approx(gamma, abs=1e-6)
        assert step.state.slots[0, j].tolist() == pytest.approx(slot, abs=1e-5)
        assert step.state.presence[0, j].item() == pytest.approx(max(p_prev, gamma), abs=1e-6)


def test_memory_update_with_round_numbers():
    """d = w = 0 gives gamma = 1/4; candidates tanh(atanh 0.5) = 0.5; p = max(p, 1/4)."""
    memory = LesionMemory(hidden=2, dim=2, dropout=0.0)
    with torch.no_grad():
        for layer in (memory.lesion, *memory.write, *memory.candidate):
            layer.weight.zero_()
            layer.bias.zero_()
        for layer in memory.candidate:
            layer.bias.fill_(math.atanh(0.5))
    state = MemoryState(torch.zeros(1, 2), torch.full((1, 3, 2), 0.9), torch.tensor([[0.1, 0.3, 0.25]]))
    step = memory.step(torch.rand(1, 2), state)
    assert torch.allclose(step.gamma, torch.full((1, 3), 0.25))
    assert torch.allclose(step.state.slots, torch.full((1, 3, 2), 0.75 * 0.9 + 0.25 * 0.5))
    assert torch.allclose(step.state.presence, torch.tensor([[0.25, 0.3, 0.25]]))
    assert [c.value for c in LESIONS] == ["polyp", "ulcer", "stenosis"]


def test_memory_detach_cuts_the_graph():
    memory = LesionMemory(hidden=2, dim=4, dropout=0.0)
    state = memory.step(torch.rand(1, 4, requires_grad=True), MemoryState.zeros(1, 4)).state
    assert state.h.requires_grad and not state.detach().h.requires_grad
    assert torch.equal(state.detach().slots, state.slots)


def test_pointmap_pretraining_loss_uses_only_hidden_valid_views():
    params = PointMapEncoderParams(channels=(2, 4))
    encoder, decoder = PointMapEncoder(params), MaskedViewDecoder(params.embed_dim, 7)
    clip = torch.rand(2, 4, 16, 112, 112)
    clip[:, 3] = 1.0
    hidden = hidden_views(2, 0.5, torch.Generator().manual_seed(0))
    assert hidden.sum(1).tolist() == [8, 8]
    loss = masked_reconstruction_loss(encoder, decoder, clip, hidden)
    loss.backward()
    assert loss.item() > 0 and encoder.project.weight.grad is not None
    moved = clip.clone()
    moved[:, :3, hidden[0]] += 1.0  # hidden views of the first clip: the encoder never sees them
    moved[1] = clip[1]
    with torch.no_grad():
        visible = (~hidden)[:, None, :, None, None].float()
        assert torch.equal(encoder(moved * visible), encoder(clip * visible))
    clip[:, 3] = 0.0  # no valid point: nothing to reconstruct
    assert masked_reconstruction_loss(encoder, decoder, clip, hidden).item() == 0.0


def test_tokenizer_is_deterministic_and_round_trips():
    corpus = ["<reasoning>Observation: a polyp upper-left.</reasoning>", "Geometry: available"] * 3
    a, b = train_tokenizer(corpus, 300), train_tokenizer(corpus, 300)
    assert a.get_vocab() == b.get_vocab()
    ids = a(corpus[0], add_special_tokens=False)["input_ids"]
    assert a.decode(ids) == corpus[0] and len(ids) < len(corpus[0]) / 2
    assert a.eos_token == "<|im_end|>" and a.convert_tokens_to_ids("<|image_pad|>") is not None


def test_full_size_config_is_the_2b_architecture():
    params = TrainParams()
    tokenizer = train_tokenizer(["a b c"], 300)
    config = architecture_config(params.full_size, tokenizer)
    assert config.text_config.hidden_size == 2048 and config.text_config.num_hidden_layers == 28
    assert config.text_config.num_attention_heads == 16 and config.vision_config.out_hidden_size == 2048
    with torch.device("meta"):
        model = Qwen3VLForConditionalGeneration(config)
    total = sum(p.numel() for p in model.parameters())
    assert 1.8e9 < total < 2.4e9, total
