"""Chunks: consecutive decisions of episodes trained side by side, encoded for one optimiser step.

A step's batch holds one segment per episode drawn for it: the next ``train.chunk_length``
decisions of each of several episodes under way (:func:`interleaved_steps`), so one LM
batch, and one step after another, mixes episodes and phases while each episode's memory
still runs through its decisions in order. The memory
runs through a segment's stride decisions in order; transition samples (stage 2)
add LM and shape terms only, since the policy's memory steps on the stride alone. The
ablation switches shape the targets: without geometry fusion no decision uses geometry
(prompt ``unavailable``, ``o_k`` ``not observable``, no clip, no shape term); without
reasoning the reasoning field is empty.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from itertools import chain
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset
from transformers import ProcessorMixin

from pipeline.rules.reconstruction import executed_state, reconstruction_command
from schemas.vocab import NavigationState, ReconstructionAction, ReconstructionState
from training.config import AblationParams, PromptParams, TokenWeightParams
from training.dataset import EndoCausalDataset
from training.frames import resize
from training.memory import LESIONS
from training.prompting import Encoded, chat_text, decision_output, encode, prompt_text, target_tokens


@dataclass(frozen=True)
class Segment:
    """One episode's consecutive decisions in a step's batch."""

    key: int  # whose memory runs through them: the episode's visit
    rows: range  # their rows in the batch, in frame order
    episode_end: bool  # the episode's last chunk: the report loss applies, then its memory resets


@dataclass(frozen=True)
class Part:
    """What the builder gets for one segment: an episode's loader samples and their geometry dropout."""

    key: int
    samples: Sequence[dict[str, Any]]
    dropped: Sequence[bool]
    episode_end: bool
    flipped: Sequence[bool] = ()  # the prompt shows the other executed state (empty: none)


@dataclass
class Chunk:
    segments: tuple[Segment, ...]
    encoded: Encoded
    clips: Tensor  # (G, 4, 16, 112, 112): the rows with geometry, in order
    geometry: Tensor  # (B,) bool: v_g after geometry dropout
    memory_rows: Tensor  # (B,) bool: stride decisions, which step the memory
    lesion: Tensor  # (B, 3) presence targets
    write: Tensor  # (B, 3) memory-write targets
    review: Tensor  # (B,) sample weight: lambda_rev for needs-review samples, else 1
    shape: Tensor  # (B,) opening-shape class (meaningful where geometry)
    report: Tensor  # (S, 3) each segment's episode polyp / ulcer / stenosis presence


class ChunkBuilder:
    """Loader samples of one or more episodes -> a ``Chunk`` (prompts, targets, token weights, memory targets)."""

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
        """One episode's segment alone (key 0)."""
        return self.batch([Part(0, samples, dropped, episode_end)])

    def batch(self, parts: Sequence[Part]) -> Chunk:
        """The parts' samples as one batch, in order, each part a segment."""
        fusion = self.ablation.geometry_fusion
        samples = [s for part in parts for s in part.samples]
        dropped = [d for part in parts for d in part.dropped]
        geometry = [fusion and s["geometry_available"] and not drop for s, drop in zip(samples, dropped)]
        flipped = [bool(f) for part in parts for f in (part.flipped or [False] * len(part.samples))]
        texts, targets = [], []
        for sample, used, flip in zip(samples, geometry, flipped):
            output = decision_output(sample, used, self.ablation.reasoning)
            state = list(ReconstructionState)[sample["reconstruction_state_prev"]] if self.controller_state else None
            if flip and state is not None:
                state, command = flipped_state(state, output.navigation_state)
                output = replace(output, reconstruction_action=command)
            text = prompt_text(sample["instruction"], self.prompt.history, state, used)
            texts.append(chat_text(self.processor, text, self.prompt.history + 1))
            targets.append(target_tokens(self.processor, output, self.token_weights))
        frames = torch.cat([torch.cat([s["history"], s["image"][None]]) for s in samples])
        frames = resize(frames, self.prompt.image_size)
        segments, start = [], 0
        for part in parts:
            rows = range(start, start + len(part.samples))
            segments.append(Segment(part.key, rows, part.episode_end))
            start = rows.stop
        return Chunk(
            segments=tuple(segments),
            encoded=encode(self.processor, texts, list(frames), targets),
            clips=torch.stack([s["clip"] for s, used in zip(samples, geometry) if used])
            if any(geometry)
            else torch.zeros(0),
            geometry=torch.tensor(geometry),
            memory_rows=torch.tensor([not s["is_transition"] for s in samples]),
            lesion=torch.tensor([[float(s[f"lesion_present_{c}"]) for c in LESIONS] for s in samples]),
            write=torch.tensor([[float(s[f"write_{c}"]) for c in LESIONS] for s in samples]),
            review=torch.tensor([self.review_weight if s["needs_review"] else 1.0 for s in samples]),
            shape=torch.tensor([s["opening_shape"] for s in samples]),
            report=torch.tensor([[float(part.samples[-1][f"report_{c}_present"]) for c in LESIONS] for part in parts]),
        )


def flipped_state(
    recorded: ReconstructionState, state: NavigationState
) -> tuple[ReconstructionState, ReconstructionAction]:
    """The other executed state than the recorded one, and the command target read against it
    (SPEC rule 8), as if the policy had reached this decision in the wrong state."""
    previous = ReconstructionState.ON if recorded is ReconstructionState.OFF else ReconstructionState.OFF
    return previous, reconstruction_command(previous, executed_state(previous, state))


def state_flips(dataset: EndoCausalDataset, share: float, draws: int, generator: torch.Generator) -> list[Tensor]:
    """``draws`` seeded masks (one per epoch) of the stride decisions whose prompt shows the other
    executed state, each with probability ``share``; no mask, and no draw, when ``share`` is 0."""
    if share == 0:
        return []
    stride = torch.tensor([not d.is_transition for d in dataset.decisions])
    return [(torch.rand(len(stride), generator=generator) < share) & stride for _ in range(draws)]


StepPlan = list[tuple[int, int, list[int], bool]]  # per segment: visit, epoch, dataset rows, the episode's last chunk


def _episode_orders(n: int, generator: torch.Generator) -> Iterator[int]:
    """Seeded random orders of ``n`` episodes, one after another, without end."""
    while True:
        yield from torch.randperm(n, generator=generator).tolist()


def interleaved_steps(
    episodes: Sequence[Sequence[list[int]]], epochs: int, open_episodes: int, per_step: int, generator: torch.Generator
) -> list[StepPlan]:
    """Every optimiser step of a stage. Each epoch visits the episodes (each a list of chunks) in a
    seeded random order; each step takes the next chunk of ``per_step`` of the visits under way,
    drawn at random. Visits open at the rate they end (one every mean-chunks / ``per_step``
    steps, from ``per_step`` at the start up to ``open_episodes``; then the next opens as one
    ends, across epoch boundaries), so the visits under way sit evenly spread over their
    episodes: a step's batch, and the steps around it, are neither one episode's consecutive
    decisions nor every episode's start or end at once (what a randomly initialised policy
    learns to echo instead of reading the image). Each episode's chunks still come in order.

    The stage ends with the last visit of its last epoch. Until then visits keep opening, from
    further seeded orders: these spill-over visits (epoch ``epochs``) are prefixes of their
    episodes, cut where the stage ends. Without them the last steps would hold only the ends of
    the last visits (the final 2 % of a stage almost no decision before the stenosis), and a
    policy trained at a constant rate ends on what it saw last. A segment's key is its visit's
    number, unique in the stage."""
    if not episodes:
        return []  # no episode to visit (the spill-over orders below would never yield one)
    real = len(episodes) * epochs
    queue = chain(
        ((epoch, e) for epoch in range(epochs) for e in torch.randperm(len(episodes), generator=generator).tolist()),
        ((epochs, e) for e in _episode_orders(len(episodes), generator)),
    )
    rate = per_step * len(episodes) / max(1, sum(map(len, episodes)))  # visits ending per step, on average
    under_way: list[list[int]] = []  # [visit, epoch, episode, next chunk]
    opened = 0
    steps: list[StepPlan] = []
    while True:
        target = min(open_episodes, per_step + int(len(steps) * rate))
        while len(under_way) < target:
            under_way.append([opened, *next(queue), 0])
            opened += 1
        if opened >= real and all(epoch == epochs for _, epoch, _, _ in under_way):
            return steps
        drawn = sorted(torch.randperm(len(under_way), generator=generator)[:per_step].tolist())
        step: StepPlan = []
        for index in drawn:
            visit, epoch, episode, chunk = under_way[index]
            last = chunk == len(episodes[episode]) - 1
            step.append((visit, epoch, episodes[episode][chunk], last))
            under_way[index][3] += 1
        under_way = [entry for entry in under_way if entry[3] < len(episodes[entry[2]])]
        steps.append(step)


class StageChunks(Dataset[Chunk]):
    """A stage's steps (:func:`interleaved_steps`) in training order; ``dropped[epoch][i]``:
    decision i's geometry is dropped in that epoch; ``flipped[epoch][i]`` (none when empty):
    its prompt shows the other executed state (:func:`flipped_state`)."""

    def __init__(
        self,
        dataset: EndoCausalDataset,
        steps: Sequence[StepPlan],
        dropped: Sequence[Tensor],
        builder: ChunkBuilder,
        flipped: Sequence[Tensor] = (),
    ) -> None:
        self.dataset, self.steps, self.dropped, self.builder = dataset, steps, dropped, builder
        self.flipped = flipped

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, index: int) -> Chunk:
        step = self.steps[index]
        samples = iter(self.dataset.samples([i for _, _, rows, _ in step for i in rows]))
        parts = [
            Part(
                visit,
                [next(samples) for _ in rows],
                [bool(self.dropped[epoch][i]) for i in rows],
                end,
                [bool(self.flipped[epoch][i]) for i in rows] if self.flipped else (),
            )
            for visit, epoch, rows, end in step
        ]
        return self.builder.batch(parts)
