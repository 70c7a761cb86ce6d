"""ModelSpec, what rebuilds a StenoVLA-3D around its backbone, and reading it from a checkpoint.

Apart from the model (no torch or transformers), so a stage that only asks how a checkpoint
was trained (its recipe, ablation switches) does not import them.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from training.config import (
    AblationParams,
    BackboneParams,
    HeadParams,
    LoraParams,
    PointMapEncoderParams,
    PromptParams,
    RecipeName,
)

CONFIG = "config.json"  # a checkpoint's spec and notes (training/checkpoint.py)


class ModelSpec(BaseModel):
    """Everything needed to rebuild the model around a backbone directory (stored in each checkpoint)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backbone: BackboneParams
    lora: LoraParams
    prompt: PromptParams
    pointmap: PointMapEncoderParams
    heads: HeadParams
    controller_state: bool
    ablation: AblationParams = AblationParams()  # the full model for checkpoints written before the switches
    recipe: RecipeName = "paper"  # train.recipe as resolved in stage 1 (training/recipe.py)
    backbone_trained: bool = False  # every backbone weight trained (and stored in the checkpoint), not LoRA alone


def read_spec(directory: Path) -> ModelSpec:
    """The spec stored in checkpoint ``directory``."""
    return ModelSpec.model_validate(json.loads((directory / CONFIG).read_text())["spec"])
