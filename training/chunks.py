"""Chunks: consecutive decisions of one episode, encoded for one optimiser step.

The memory runs through a chunk's stride decisions in order; transition samples (stage 2)
add LM and shape terms only, since the policy's memory steps on the stride alone. The
ablation switches shape the targets: without geometry fusion no decision uses geometry
(prompt ``unavailable``, ``o_k`` ``not observable``, no clip, no shape term); without
reasoning the reasoning field is empty.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset
from transformers import ProcessorMixin

from schemas.vocab import ReconstructionState
from training.config import AblationParams, PromptParams, TokenWeightParams
from training.dataset import EndoCausalDataset
from training.frames import resize
from training.memory import LESIONS
from training.prompting import Encoded, chat_text, decision_output, encode, prompt_text, target_tokens


@dataclass
class Chunk:
    episode_id: str
    encoded: Encoded
    clips: Tensor  # (G, 4, 16, 112, 112): the rows with geometry, in order
    geometry: Tensor  # (B,) bool: v_g after geometry dropout
    memory_rows: Tensor  # (B,) bool: stride decisions, which step the memory
    lesion: Tensor  # (B, 3) presence targets
    write: Tensor  # (B, 3) memory-write targets
    review: Tensor  # (B,) sample weight: lambda_rev for needs-review samples, else 1
    shape: Tensor  # (B,) opening-shape class (meaningful where geometry)
    report: Tensor  # (3,) the episode's polyp / ulcer / stenosis presence
    episode_end: bool  # the episode's last chunk: the report loss applies


class ChunkBuilder:
    """Loader samples of one episode -> a ``Chunk`` (prompts, targets, token weights, memory targets)."""

    def __init__(
        self,
        processor: ProcessorMixin,
        prompt: PromptParams,
        controller_state: bool,
        token_weights: TokenWeightParams,
        review_weight: float,
        ablation: AblationParams,
    ) -> None:
        self.processor = processor
        self.prompt = prompt
        self.controller_state = controller_state
        self.token_weights = token_weights
        self.review_weight = review_weight
        self.ablation = ablation

    def __call__(self, samples: Sequence[dict[str, Any]], dropped: Sequence[bool], episode_end: bool) -> Chunk:
        fusion = self.ablation.geometry_fusion
        geometry = [fusion and s["geometry_available"] and not drop for s, drop in zip(samples, dropped)]
        texts, targets = [], []
        for sample, used in zip(samples, geometry):
            state = list(ReconstructionState)[sample["reconstruction_state_prev"]] if self.controller_state else None
            text = prompt_text(sample["instruction"], self.prompt.history, state, used)
            texts.append(chat_text(self.processor, text, self.prompt.history + 1))
            output = decision_output(sample, used, self.ablation.reasoning)
            targets.append(target_tokens(self.processor, output, self.token_weights))
        frames = torch.cat([torch.cat([s["history"], s["image"][None]]) for s in samples])
        frames = resize(frames, self.prompt.image_size)
        flag = torch.tensor(geometry)
        last = samples[-1]
        return Chunk(
            episode_id=last["episode_id"],
            encoded=encode(self.processor, texts, list(frames), targets),
            clips=torch.stack([s["clip"] for s, used in zip(samples, geometry) if used])
            if any(geometry)
            else torch.zeros(0),
            geometry=flag,
            memory_rows=torch.tensor([not s["is_transition"] for s in samples]),
            lesion=torch.tensor([[float(s[f"lesion_present_{c}"]) for c in LESIONS] for s in samples]),
            write=torch.tensor([[float(s[f"write_{c}"]) for c in LESIONS] for s in samples]),
            review=torch.tensor([self.review_weight if s["needs_review"] else 1.0 for s in samples]),
            shape=torch.tensor([s["opening_shape"] for s in samples]),
            report=torch.tensor([float(last[f"report_{c}_present"]) for c in LESIONS]),
            episode_end=episode_end,
        )


class EpochChunks(Dataset[Chunk]):
    """One epoch's chunks in training order; ``dropped[i]``: decision i's geometry is dropped this epoch."""

    def __init__(
        self,
        dataset: EndoCausalDataset,
        chunks: Sequence[tuple[list[int], bool]],
        dropped: Tensor,
        builder: ChunkBuilder,
    ) -> None:
        self.dataset, self.chunks, self.dropped, self.builder = dataset, chunks, dropped, builder

    def __len__(self) -> int:
        return len(self.chunks)

    def __getitem__(self, index: int) -> Chunk:
        rows, end = self.chunks[index]
        return self.builder(self.dataset.samples(rows), [bool(self.dropped[i]) for i in rows], end)
