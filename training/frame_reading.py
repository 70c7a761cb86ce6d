"""Does a trained StenoVLA-3D read its frames? The check behind the README's recipe sweep.

The teacher-forced LM loss of a split's recorded stride decisions (those the open-loop
evaluation replays) with their own frames, and again with the frames (current and history
together) dealt out among the same decisions by a seeded permutation. A model that reads
the image does worse on the shuffled ones; one that only echoes the text prior scores both
the same. Geometry is withheld in both passes (v_g = 0), so only the frames differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from pipeline.evaluation.open_loop import episode_decisions
from schemas.vocab import Split
from training.chunks import ChunkBuilder
from training.config import TokenWeightParams
from training.dataset import EndoCausalDataset
from training.model import StenoVLA3D


@dataclass(frozen=True)
class FrameReading:
    own_frames: float  # mean LM loss per decision, each with its own frames
    shuffled_frames: float  # the same decisions, frames permuted among them
    decisions: int

    def as_metrics(self) -> dict[str, float | int]:
        return {
            "lm_loss_own_frames": round(self.own_frames, 6),
            "lm_loss_shuffled_frames": round(self.shuffled_frames, 6),
            "gap": round(self.shuffled_frames - self.own_frames, 6),
            "decisions": self.decisions,
        }


def frame_reading(model: StenoVLA3D, root: Path, split: Split, seed: int, batch: int = 32) -> FrameReading:
    """The own-vs-shuffled-frames LM loss of ``split``'s recorded stride decisions (unit token
    weights, no review weighting), in batches of ``batch``."""
    spec = model.spec
    dataset = EndoCausalDataset(root, split, history=spec.prompt.history, image_size=spec.prompt.image_size)
    index = {id(d): i for i, d in enumerate(dataset.decisions)}
    rows = [index[id(d)] for _, decisions in episode_decisions(dataset) for d in decisions]
    if not rows:
        raise ValueError(f"{root}: the {split.value} split has no recorded stride decision to check")
    permutation = torch.randperm(len(rows), generator=torch.Generator().manual_seed(seed)).tolist()
    builder = ChunkBuilder(model.processor, spec.prompt, spec.controller_state, TokenWeightParams(), 1.0, spec.ablation)
    device = next(model.parameters()).device
    totals = [0.0, 0.0]  # own frames, shuffled frames
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for first in range(0, len(rows), batch):
            span = range(first, min(first + batch, len(rows)))
            samples = dataset.samples([rows[i] for i in span])
            donors = dataset.samples([rows[permutation[i]] for i in span])
            swapped = [{**s, "image": d["image"], "history": d["history"]} for s, d in zip(samples, donors)]
            for which, shown in enumerate((samples, swapped)):
                chunk = builder(shown, [True] * len(span), False)  # every row's geometry dropped
                geometry = chunk.geometry.to(device)
                out = model.decision_pass(chunk.encoded.to(device), model.geometry(chunk.clips, geometry), geometry)
                assert out.lm_loss is not None
                totals[which] += out.lm_loss.sum().item()
    model.train(was_training)
    return FrameReading(totals[0] / len(rows), totals[1] / len(rows), len(rows))
