"""A tiny StenoVLA-3D for tests: the pipeline's own tiny backbone builder, small frames, synthetic episodes.

``synthetic_episode`` gives loader-shaped samples (what ``EndoCausalDataset.samples`` returns)
with lesion, write, report and geometry targets, so the model, losses, checkpoint and policy
are exercised without building a dataset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.rules.point_map_pack import MAP_SHAPE, VIEWS
from schemas.vocab import MotionAction, NavigationState, OpeningShape, ReconstructionAction, ReconstructionState
from training.chunks import Chunk, ChunkBuilder
from training.config import BackboneParams, PointMapEncoderParams, PromptParams, TrainParams
from training.model import StenoVLA3D
from training.pointmap_encoder import PointMapEncoder
from training.spec import ModelSpec
from training.tiny_backbone import build_tiny_backbone

INSTRUCTION = "Navigate the endoscope through the lumen."
IMAGE = (32, 32)


def tiny_params(**train: Any) -> TrainParams:
    """The default TrainParams with 32 x 32 frames, one history frame and a narrow f_psi."""
    base = TrainParams(
        prompt=PromptParams(image_size=IMAGE, history=1),
        pointmap=PointMapEncoderParams(channels=(4, 8)),
    )
    return base.model_copy(update=train)


def synthetic_episode(episode_id: str, steps: int, seed: int, geometry_from: int = 2) -> list[dict[str, Any]]:
    """Loader-shaped samples of one episode: a polyp seen from step 1, geometry from ``geometry_from``."""
    generator = torch.Generator().manual_seed(seed)
    frames = [torch.randint(0, 256, (3, 40, 48), dtype=torch.uint8, generator=generator) for _ in range(steps)]
    samples = []
    for k in range(steps):
        geometry = k >= geometry_from
        clip = torch.rand(MAP_SHAPE[0], VIEWS, *MAP_SHAPE[1:], generator=generator) if geometry else None
        if clip is not None:
            clip[3] = (clip[3] > 0.2).float()
        samples.append(
            {
                "episode_id": episode_id,
                "frame_index": 4 * k,
                "step": k + 1,
                "is_transition": False,
                "needs_review": k == 1,
                "image": frames[k],
                "history": torch.stack([frames[max(k - 1, 0)]]),
                "instruction": INSTRUCTION,
                "geometry_available": geometry,
                "clip": clip if clip is not None else torch.zeros(MAP_SHAPE[0], VIEWS, *MAP_SHAPE[1:]),
                "reasoning": f"Observation: a polyp at step {k + 1}. Decision: advance.",
                "navigation_state": list(NavigationState).index(
                    NavigationState.PREPARE_STENOSIS_ENTRY if geometry else NavigationState.EXPLORE_LUMEN
                ),
                "safety_constraint": 0,
                "opening_shape": list(OpeningShape).index(
                    OpeningShape.ELLIPTICAL if geometry else OpeningShape.NOT_OBSERVABLE
                ),
                "motion_action": list(MotionAction).index(MotionAction.FORWARD if k % 2 else MotionAction.UP_LEFT),
                "reconstruction_action": list(ReconstructionAction).index(
                    ReconstructionAction.ACTIVATE_3D if k == geometry_from else ReconstructionAction.NO_CHANGE
                ),
                "reconstruction_state_prev": list(ReconstructionState).index(
                    ReconstructionState.ON if k > geometry_from else ReconstructionState.OFF
                ),
                "lesion_present_polyp": True,
                "lesion_present_ulcer": False,
                "lesion_present_stenosis": geometry,
                "write_polyp": k == 0,
                "write_ulcer": False,
                "write_stenosis": k == geometry_from,
                "report_polyp_present": True,
                "report_ulcer_present": False,
                "report_stenosis_present": True,
            }
        )
    return samples


def corpus(episodes: list[list[dict[str, Any]]]) -> list[str]:
    from pipeline.rules.output_format import format_output
    from training.prompting import decision_output, prompt_text

    texts = [prompt_text(INSTRUCTION, 1, s, g) for s in (None, *ReconstructionState) for g in (True, False)]
    for sample in (s for episode in episodes for s in episode):
        texts += [format_output(decision_output(sample, g)) for g in (True, False)]
    return texts


def build_tiny_vla(
    directory: Path, params: TrainParams, episodes: list[list[dict[str, Any]]], backbone_trained: bool = False
) -> StenoVLA3D:
    """The tiny backbone built into ``directory`` by the pipeline's builder, LoRA, a seeded f_psi and
    new heads; ``backbone_trained``: the scratch recipe's model (every backbone weight trainable)."""
    backbone = build_tiny_backbone(directory / "backbone", corpus(episodes), params.tiny, params.seed)
    torch.manual_seed(params.seed)
    encoder = PointMapEncoder(params.pointmap)
    spec = ModelSpec(
        backbone=BackboneParams(checkpoint=str(backbone)),
        lora=params.lora,
        prompt=params.prompt,
        pointmap=params.pointmap,
        heads=params.heads,
        controller_state=True,
        ablation=params.ablation,
        recipe="scratch" if backbone_trained else "paper",
        backbone_trained=backbone_trained,
    )
    return StenoVLA3D.build(spec, encoder)


def episode_chunks(model: StenoVLA3D, params: TrainParams, episode: list[dict[str, Any]], length: int) -> list[Chunk]:
    """The episode's chunks (geometry kept), built by the training ChunkBuilder with stage 2's token weights."""
    builder = ChunkBuilder(
        model.processor, model.spec.prompt, True, params.stage2.token_weights, params.loss.review, model.spec.ablation
    )
    starts = range(0, len(episode), length)
    return [
        builder(episode[s : s + length], [False] * len(episode[s : s + length]), s + length >= len(episode))
        for s in starts
    ]
