"""train stage (``train@stage1``, ``train@stage2``): StenoVLA-3D's two training stages (SPEC §4 Training)."""

from __future__ import annotations

from pathlib import Path

from training.config import TrainParams
from training.train import train_stage


def train(
    stage: int,
    data: Path,
    out: Path,
    metrics: Path,
    train: TrainParams,
    pointmap: Path | None,
    init: Path | None,
    frame_cache: Path | None = None,
) -> dict[str, float]:
    """Train ``stage`` (1: from the pretrained f_psi ``pointmap``; 2: from the stage 1 checkpoint ``init``),
    the loader's frames cached in ``frame_cache`` (None: a temporary directory)."""
    return train_stage(train, stage, data, out, metrics, encoder_dir=pointmap, init=init, frame_cache=frame_cache)
