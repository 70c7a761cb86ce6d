"""Latency of one policy decision (six fields, at most 192 new tokens, greedy), with and without the KV cache.

A decision is the whole ``StenoVLAPolicy.decide``: prompt pass, memory and report update,
and greedy decoding. Decoding is forced to ``max_new_tokens`` so that trained and random
weights are timed on the same worst-case length (free decoding: a forced length is not
constrained to the format). ``full_size_policy`` builds the 2B
architecture (``train.full_size``) with random weights, e.g. in bf16 on a GPU.
"""

from __future__ import annotations

import platform
import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch
from transformers import AutoProcessor

from pipeline.config import Params
from pipeline.rules.point_map_pack import MAP_SHAPE, VIEWS
from pipeline.runtime.policy import Observation
from schemas.vocab import ReconstructionState
from training.config import BackboneParams, PromptParams
from training.device import DTYPES
from training.model import StenoVLA3D
from training.pointmap_encoder import PointMapEncoder
from training.policy import StenoVLAPolicy
from training.spec import ModelSpec
from training.tiny_backbone import random_backbone


@dataclass(frozen=True)
class Timing:
    use_cache: bool
    seconds: list[float]
    new_tokens: int

    def line(self) -> str:
        spread = statistics.stdev(self.seconds) if len(self.seconds) > 1 else 0.0
        cache = "on " if self.use_cache else "off"
        return (
            f"KV cache {cache}: {statistics.mean(self.seconds):.3f} +- {spread:.3f} s per decision "
            f"({self.new_tokens} new tokens, {len(self.seconds)} decisions)"
        )


def synthetic_observation(params: Params, history: int) -> Observation:
    """A camera-sized random frame with its history, geometry available (a random valid clip), state ON."""
    rng = np.random.default_rng(params.train.seed)
    shape = (params.sample.height, params.sample.width, 3)
    frames = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(history + 1)]
    clip = rng.random((MAP_SHAPE[0], VIEWS, *MAP_SHAPE[1:]), dtype=np.float32)
    clip[3] = 1.0
    return Observation(
        step=history + 1,
        frame_index=4 * history,
        image=frames[-1],
        history=tuple(frames[:-1]),
        instruction=params.assemble.instruction,
        reconstruction_state=ReconstructionState.ON,
        geometry_available=True,
        clip=clip,
    )


def full_size_policy(params: Params, device: torch.device, dtype: str) -> StenoVLAPolicy:
    """The 2B architecture with random weights (processor from ``train.backbone.checkpoint``), LoRA
    (merged, as in a policy loaded from a checkpoint) and heads."""
    p = params.train
    processor = AutoProcessor.from_pretrained(p.backbone.checkpoint)
    base = random_backbone(p.full_size, processor.tokenizer, p.seed, DTYPES[dtype], device)
    spec = ModelSpec(
        backbone=BackboneParams(checkpoint="random:full_size", dtype=dtype),
        lora=p.lora,
        prompt=PromptParams(image_size=p.latency.full_size_image_size, history=p.prompt.history),
        pointmap=p.pointmap,
        heads=p.heads,
        controller_state=True,
        ablation=p.ablation,
    )
    model = StenoVLA3D.wrap(base, processor, PointMapEncoder(p.pointmap), spec).to(device)
    return StenoVLAPolicy(model.merge_lora(), p.decode)  # as a policy from a checkpoint decides


def time_decisions(policy: StenoVLAPolicy, observation: Observation, decisions: int, use_cache: bool) -> Timing:
    """Wall-clock seconds of ``decisions`` decisions after one warm-up, decoding exactly max_new_tokens."""
    policy.decode = policy.decode.model_copy(update={"use_cache": use_cache})
    policy.min_new_tokens = policy.decode.max_new_tokens
    synchronise = torch.cuda.synchronize if policy.device.type == "cuda" else (lambda: None)
    policy.reset()
    policy.decide(observation)
    seconds = []
    for _ in range(decisions):
        synchronise()
        start = time.perf_counter()
        policy.decide(observation)
        synchronise()
        seconds.append(time.perf_counter() - start)
    return Timing(use_cache, seconds, policy.last_new_tokens)


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU {platform.processor() or platform.machine()} ({torch.get_num_threads()} threads)"


def bench_policy(policy: StenoVLAPolicy, params: Params, label: str) -> list[str]:
    """Report lines: the model, the device, then one line with and one without the KV cache."""
    observation = synthetic_observation(params, policy.history)
    dtype = next(policy.model.causal_lm.parameters()).dtype
    lines = [f"policy latency: {label}, {str(dtype).removeprefix('torch.')}, on {device_name(policy.device)}"]
    for use_cache in (False, True):
        lines.append(time_decisions(policy, observation, params.train.latency.decisions, use_cache).line())
    return lines
