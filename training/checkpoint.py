"""Checkpoints: the trainable parts (LoRA adapter, new modules), the frozen f_psi and the spec to rebuild.

Layout of a checkpoint directory:
  config.json                  ModelSpec (backbone directory, LoRA, prompt, f_psi, heads, ablation) and notes
  lora/                        the peft adapter (adapter_config.json, adapter_model.safetensors)
  modules.safetensors          phi and gate, F_proj, GRU, lesion memory, report network, shape head
                               (those the ablation keeps)
  pointmap_encoder.safetensors f_psi (frozen, copied from the pretraining stage)
  backbone.safetensors         the backbone's trained weights, only when the recipe trains them
                               (``spec.backbone_trained``, the scratch recipe)
A frozen backbone is not copied: ``config.json`` names its directory, which also gives the
architecture, tokenizer and processor of a trained one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from schemas.atomic import atomic_path
from training.errors import TrainingError
from training.model import StenoVLA3D
from training.pointmap_encoder import PointMapEncoder
from training.spec import CONFIG, ModelSpec, read_spec

ADAPTER, MODULES, ENCODER = "lora", "modules.safetensors", "pointmap_encoder.safetensors"
BACKBONE = "backbone.safetensors"


def save_checkpoint(model: StenoVLA3D, directory: Path, notes: dict[str, Any] | None = None) -> Path:
    """Write the checkpoint into ``directory`` (replaced atomically)."""
    if model.merged:
        raise TrainingError(
            f"{directory}: a model with its LoRA merged (inference only) cannot be saved as a checkpoint"
        )
    modules = {
        f"{name}.{key}": value.detach().cpu().contiguous()
        for name, module in model.new_modules().items()
        for key, value in module.state_dict().items()
    }
    config = {"spec": model.spec.model_dump(mode="json"), "notes": notes or {}}
    with atomic_path(directory) as tmp:
        tmp.mkdir()
        model.backbone.save_pretrained(tmp / ADAPTER)
        save_file(modules, tmp / MODULES)
        save_file({k: v.cpu().contiguous() for k, v in model.encoder.state_dict().items()}, tmp / ENCODER)
        if model.spec.backbone_trained:
            save_file(model.backbone_weights(), tmp / BACKBONE)
        (tmp / CONFIG).write_text(json.dumps(config, indent=2) + "\n")
    return directory


def load_checkpoint(
    directory: Path, spec: ModelSpec | None = None, trainable: bool = False, device: torch.device | None = None
) -> StenoVLA3D:
    """Rebuild the model saved in ``directory`` (``spec`` overrides the stored one, e.g. a later stage's prompt)."""
    spec = spec or read_spec(directory)
    encoder = PointMapEncoder(spec.pointmap)
    encoder.load_state_dict(load_file(directory / ENCODER))
    weights = load_file(directory / BACKBONE) if spec.backbone_trained else None
    model = StenoVLA3D.build(spec, encoder, adapter=directory / ADAPTER, trainable=trainable, weights=weights)
    state = load_file(directory / MODULES)
    for name, module in model.new_modules().items():
        prefix = f"{name}."
        module.load_state_dict({k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)})
    return model.to(device) if device is not None else model
