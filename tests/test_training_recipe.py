"""train.recipe: the spec's recipe for a pretrained checkpoint, every weight for the random tiny backbone."""

from __future__ import annotations

import json

import pytest

from tests.tiny_vla import corpus, synthetic_episode, tiny_params
from training.config import BackboneParams
from training.recipe import RANDOM_WEIGHTS_MARKER, has_random_weights, resolve_recipe
from training.tiny_backbone import build_tiny_backbone


@pytest.fixture(scope="module")
def tiny_backbone(tmp_path_factory):
    params = tiny_params()
    return build_tiny_backbone(
        tmp_path_factory.mktemp("tiny") / "backbone", corpus([synthetic_episode("e", 2, 1)]), params.tiny, params.seed
    )


def _with_checkpoint(checkpoint, recipe="auto"):
    return tiny_params(backbone=BackboneParams(checkpoint=str(checkpoint)), recipe=recipe)


def test_build_backbone_notes_its_random_weights_and_auto_trains_every_weight(tiny_backbone):
    note = json.loads((tiny_backbone / RANDOM_WEIGHTS_MARKER).read_text())
    assert note["weights"] == "random" and has_random_weights(tiny_backbone)
    name, recipe = resolve_recipe(_with_checkpoint(tiny_backbone))
    assert name == "scratch" and recipe.backbone_trainable


def test_a_real_checkpoint_selects_the_papers_recipe(tmp_path):
    """A pretrained checkpoint (a from_pretrained directory build_backbone did not make): the spec's recipe."""
    real = tmp_path / "Cosmos-Reason2-2B"
    real.mkdir()
    (real / "config.json").write_text(json.dumps({"model_type": "qwen3_vl"}))
    name, recipe = resolve_recipe(_with_checkpoint(real))
    assert name == "paper" and not recipe.backbone_trainable
    assert (recipe.lr_lora, recipe.lr_other, recipe.stage1_epochs, recipe.stage2_epochs) == (5e-6, 5e-5, 3, 1)


def test_an_explicit_recipe_wins(tiny_backbone):
    assert resolve_recipe(_with_checkpoint(tiny_backbone, "paper"))[0] == "paper"
