"""build_backbone stage: the tiny offline Qwen3-VL default backbone (train.tiny, random weights).

Its BPE tokenizer is learnt from the training split's texts; unused when
``train.backbone.checkpoint`` names a real checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from training.config import TrainParams
from training.dataset import EndoCausalDataset
from training.tiny_backbone import build_tiny_backbone, dataset_corpus


def build_backbone(data: Path, out: Path, train: TrainParams) -> str:
    """Build the backbone from ``data``'s training texts into ``out``; returns a one-line summary."""
    p = train
    corpus = dataset_corpus(EndoCausalDataset(data, "train", history=p.prompt.history), p.prompt.history)
    build_tiny_backbone(out, corpus, p.tiny, p.seed)
    return f"tiny Qwen3-VL (d = {p.tiny.hidden_size}, {p.tiny.layers} layers) from {len(corpus)} texts -> {out}"
