"""The frame-reading check of a trained StenoVLA-3D (training/frame_reading.py) on the tiny assembled dataset."""

from __future__ import annotations

import torch

from pipeline.evaluation.open_loop import episode_decisions
from schemas.vocab import Split
from tests.test_assemble import built
from tests.tiny_vla import build_tiny_vla, synthetic_episode, tiny_params
from training.dataset import EndoCausalDataset
from training.frame_reading import frame_reading

__all__ = ["built"]
SPLIT = Split.TRAIN  # the tiny dataset's 2 recordings are both in train


def test_a_model_blind_to_its_frames_scores_own_and_shuffled_the_same(built, tmp_path):
    root = built / "data/endocausal"
    model = build_tiny_vla(tmp_path, tiny_params(), [synthetic_episode("ep", 6, seed=1)])
    stride = sum(len(d) for _, d in episode_decisions(EndoCausalDataset(root, SPLIT, history=4)))

    model.train()
    seeing = frame_reading(model, root, SPLIT, seed=0, batch=5)
    assert model.training, "the model's mode is given back"
    assert seeing.decisions == stride > 5, "every recorded stride decision, over several batches"
    assert seeing == frame_reading(model, root, SPLIT, seed=0, batch=5), "seeded: the same check twice"
    assert seeing.own_frames != seeing.shuffled_frames, "a live vision tower: other frames, another loss"
    metrics = seeing.as_metrics()
    assert metrics["gap"] == round(seeing.shuffled_frames - seeing.own_frames, 6)

    with torch.no_grad():  # a vision tower whose every output is the same: the frames cannot matter
        for name, p in model.causal_lm.named_parameters():
            if "visual." in name:
                p.zero_()
    blind = frame_reading(model, root, SPLIT, seed=0, batch=5)
    assert abs(blind.own_frames - blind.shuffled_frames) < 1e-6 * blind.own_frames
