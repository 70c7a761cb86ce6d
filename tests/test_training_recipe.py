"""train.recipe: the spec's recipe for a pretrained checkpoint, every weight for the random tiny backbone."""

from __future__ import annotations

import json

import pytest
import torch

from tests.tiny_vla import corpus, synthetic_episode, tiny_params
from training.config import BackboneParams, RecipesParams
from training.recipe import RANDOM_WEIGHTS_MARKER, has_random_weights, resolve_recipe
from training.tiny_backbone import build_tiny_backbone
from training.train import optimiser_and_schedule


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
    assert recipe.rates(2) == recipe.rates(1) == {"backbone": 0.0, "lora": 5e-6, "other": 5e-5}, (
        "SPEC 4: one set of rates"
    )


def test_an_explicit_recipe_wins(tiny_backbone):
    assert resolve_recipe(_with_checkpoint(tiny_backbone, "paper"))[0] == "paper"


def test_the_scratch_recipe_trains_stage_two_at_a_tenth_of_stage_ones_rates():
    """At stage 1's rates stage 2 unlearnt stage 1's steering on 64 recordings (README); the
    optimiser gets each group's rate for its stage."""
    scratch = RecipesParams().scratch
    assert scratch.rates(1) == {"backbone": 1e-3, "lora": 1e-3, "other": 1e-3}
    assert scratch.rates(2) == pytest.approx({"backbone": 1e-4, "lora": 1e-4, "other": 1e-4})
    groups = {
        "backbone": [torch.nn.Parameter(torch.zeros(2))],
        "lora": [],
        "other": [torch.nn.Parameter(torch.zeros(1))],
    }
    no_warmup = scratch.model_copy(update={"warmup_steps": 0})
    for stage, rate in ((1, 1e-3), (2, 1e-4)):
        optimiser, _ = optimiser_and_schedule(groups, no_warmup, 0.01, 10, stage)
        assert [g["lr"] for g in optimiser.param_groups] == pytest.approx([rate, rate]), (
            "the empty LoRA group is left out"
        )
