"""A tiny randomly-initialised Depth Anything 3, built offline; runs inside ``.venv-da3``.

``python tests/tiny_da3.py OUT_DIR`` writes a checkpoint directory that the DA3 worker loads
with ``DepthAnything3.from_pretrained(OUT_DIR)``, the path real checkpoints take
(../shared/MODELS.md). Besides ``config.json`` and ``model.safetensors`` it holds the
architecture preset ``da3-tiny.yaml``, which the worker registers before loading; the
preset's backbone is :class:`TinyDinoV2` from this module, so the worker needs ``tests/``
on its PYTHONPATH. Seeded: the same call writes the same weights.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from depth_anything_3.model.dinov2.vision_transformer import DinoVisionTransformer
from torch import nn

MODEL_NAME = "da3-tiny"
SEED = 0

PRESET = """\
__object__: {path: depth_anything_3.model.da3, name: DepthAnything3Net, args: as_params}
net:
  __object__: {path: tiny_da3, name: TinyDinoV2, args: as_params}
  out_layers: [0, 1, 2, 3]
  alt_start: 2
  qknorm_start: 2
  rope_start: 2
head:
  __object__: {path: depth_anything_3.model.dualdpt, name: DualDPT, args: as_params}
  dim_in: 128
  output_dim: 2
  features: 16
  out_channels: [8, 16, 32, 64]
cam_enc:
  __object__: {path: depth_anything_3.model.cam_enc, name: CameraEnc, args: as_params}
  dim_out: 64
  num_heads: 4
  trunk_depth: 1
cam_dec:
  __object__: {path: depth_anything_3.model.cam_dec, name: CameraDec, args: as_params}
  dim_in: 128
"""


class TinyDinoV2(nn.Module):
    """DA3's DinoV2 wrapper at embed 64, depth 4, 4 heads (the real one only knows ViT-S/B/L/G)."""

    def __init__(self, out_layers: list[int], alt_start: int, qknorm_start: int, rope_start: int) -> None:
        super().__init__()
        self.out_layers = out_layers
        self.pretrained = DinoVisionTransformer(
            img_size=518,
            patch_size=14,
            embed_dim=64,
            depth=4,
            num_heads=4,
            mlp_ratio=4,
            alt_start=alt_start,
            qknorm_start=qknorm_start,
            rope_start=rope_start,
            cat_token=True,
        )

    def forward(self, x: torch.Tensor, **kwargs: object) -> tuple:
        return self.pretrained.get_intermediate_layers(x, self.out_layers, **kwargs)


def build_tiny_da3(out_dir: Path) -> Path:
    """Write the tiny checkpoint (weights, config, preset) to ``out_dir`` and return it."""
    from depth_anything_3.api import DepthAnything3
    from depth_anything_3.registry import MODEL_REGISTRY

    out_dir.mkdir(parents=True, exist_ok=True)
    preset = out_dir / f"{MODEL_NAME}.yaml"
    preset.write_text(PRESET)
    MODEL_REGISTRY[MODEL_NAME] = str(preset)
    torch.manual_seed(SEED)
    DepthAnything3(model_name=MODEL_NAME).save_pretrained(out_dir)
    return out_dir


if __name__ == "__main__":
    build_tiny_da3(Path(sys.argv[1]))
