"""Which recipe trains the backbone (``train.recipe``): the spec's for a pretrained checkpoint,
every weight for the randomly initialised one that ``build_backbone`` makes."""

from __future__ import annotations

import json
from pathlib import Path

from training.config import RecipeName, RecipeParams, TrainParams

RANDOM_WEIGHTS_MARKER = "endocausal_backbone.json"  # build_backbone's note beside the weights it drew


def has_random_weights(checkpoint: str | Path) -> bool:
    """The backbone directory holds weights ``build_backbone`` drew at random (its note says so)."""
    marker = Path(checkpoint) / RANDOM_WEIGHTS_MARKER
    return marker.is_file() and json.loads(marker.read_text()).get("weights") == "random"


def resolve_recipe(params: TrainParams) -> tuple[RecipeName, RecipeParams]:
    """The active recipe's name and settings; ``auto`` picks ``scratch`` for random weights, else ``paper``."""
    name: RecipeName
    if params.recipe == "auto":
        name = "scratch" if has_random_weights(params.backbone.checkpoint) else "paper"
    else:
        name = params.recipe
    return name, getattr(params.recipes, name)
