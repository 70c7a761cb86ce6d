"""build_backbone stage: the tiny offline Qwen3-VL default backbone (train.tiny, random weights).

Its BPE tokenizer is learnt from the training split's texts; unused when
``train.backbone.checkpoint`` names a real checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from transformers import AutoTokenizer

from training.config import TrainParams
from training.dataset import EndoCausalDataset
from training.prompting import check_token_budget
from training.tiny_backbone import build_tiny_backbone, dataset_corpus


def build_backbone(data: Path, out: Path, train: TrainParams) -> str:
    """Build the backbone from ``data``'s training texts into ``out``; returns a one-line summary."""
    p = train
    dataset = EndoCausalDataset(data, "train", history=p.prompt.history)
    corpus = dataset_corpus(dataset, p.prompt.history)
    build_tiny_backbone(out, corpus, p.tiny, p.seed)
    longest = check_token_budget(AutoTokenizer.from_pretrained(out), dataset.decisions, p.decode.max_new_tokens)
    return (
        f"tiny Qwen3-VL (d = {p.tiny.hidden_size}, {p.tiny.layers} layers) from {len(corpus)} texts -> {out}; "
        f"longest target {longest} of {p.decode.max_new_tokens} tokens"
    )
