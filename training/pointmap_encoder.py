"""f_psi, the PointMap3D encoder (z_g in R^256): the network, and its saved, frozen form.

Its pretraining stage is :mod:`training.pointmap_pretrain`; StenoVLA-3D loads the frozen
encoder from here without importing that stage's logger.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from pipeline.rules.point_map_pack import MAP_SHAPE
from schemas.atomic import atomic_path
from training.config import PointMapEncoderParams

ENCODER_FILE, CONFIG_FILE = "encoder.safetensors", "config.json"


class PointMapEncoder(nn.Module):
    """C3D-style f_psi: blocks of 3x3x3 convolution, ReLU and max pooling, then mean pooling and a linear map.

    The first block pools space only (as C3D's pool1); the others pool time and space by 2.
    """

    def __init__(self, params: PointMapEncoderParams) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = MAP_SHAPE[0]
        for i, channels in enumerate(params.channels):
            layers += [
                nn.Conv3d(width, channels, kernel_size=3, padding=1),
                nn.ReLU(inplace=True),
                nn.MaxPool3d((1, 2, 2) if i == 0 else 2),
            ]
            width = channels
        self.features = nn.Sequential(*layers)
        self.project = nn.Linear(width, params.embed_dim)

    def forward(self, clip: Tensor) -> Tensor:
        """(B, 4, 16, 112, 112) packed point maps -> z_g (B, embed_dim)."""
        return self.project(self.features(clip).mean(dim=(2, 3, 4)))


def save_encoder(encoder: PointMapEncoder, params: PointMapEncoderParams, directory: Path, loss: float) -> None:
    """Weights and config into ``directory`` (replaced atomically); ``loss``: the last epoch's mean."""
    config = {"params": params.model_dump(mode="json"), "objective": "masked point-map reconstruction", "loss": loss}
    with atomic_path(directory) as tmp:
        tmp.mkdir()
        save_file({k: v.contiguous() for k, v in encoder.state_dict().items()}, tmp / ENCODER_FILE)
        (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")


def load_encoder(directory: Path) -> tuple[PointMapEncoder, PointMapEncoderParams]:
    """The frozen encoder saved by ``save_encoder`` (eval mode, no gradients)."""
    params = PointMapEncoderParams.model_validate(json.loads((directory / CONFIG_FILE).read_text())["params"])
    encoder = PointMapEncoder(params)
    encoder.load_state_dict(load_file(directory / ENCODER_FILE))
    return freeze(encoder), params


def freeze(module: nn.Module) -> nn.Module:
    module.requires_grad_(False)
    return module.eval()
