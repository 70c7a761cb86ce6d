"""pretrain_pointmap stage: the PointMap3D encoder f_psi, pretrained by masked point-map reconstruction."""

from __future__ import annotations

from pathlib import Path

from training.config import TrainParams
from training.pointmap_pretrain import pretrain_pointmap as pretrain


def pretrain_pointmap(data: Path, out: Path, metrics: Path, train: TrainParams) -> dict[str, float]:
    """Pretrain on ``data``'s training clips into ``out`` (dvclive under ``metrics``); returns the summary."""
    return pretrain(data, out, metrics, train)
