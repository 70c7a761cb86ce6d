"""The two StenoVLA-3D training stages (SPEC §4 Training) and their losses.

L = l_LM L_LM + l_lesion L_lesion + l_write L_write + l_report L_report + l_shape L_shape, per step:
- L_LM: per sample, the token-weighted mean cross-entropy of its target; needs-review samples
  count lambda_rev; mean over the step's samples.
- L_lesion, L_write: binary cross-entropy of d_k and w_k on the stride decisions' presence and
  write labels (write: positive-class weight = negatives / positives of the training split),
  lambda_rev-weighted, mean over decisions and classes.
- L_shape: cross-entropy of W_o z_g on the decisions whose geometry is used (v_g = 1).
- L_report: binary cross-entropy of the report heads on the episode's presence targets, in
  the episode's last chunk (mean over the episodes that end in the step).
Each epoch visits the episodes in a seeded random order, the recipe's ``open_episodes`` under
way at once; a step takes the next chunk of ``train.chunk_length`` decisions of
``episodes_per_step`` of them drawn at random (training/chunks.py ``interleaved_steps``), so
its LM batch, and one step after the next, mix episodes and phases (one episode at a time
leaves a randomly initialised backbone blind to the image: README "StenoVLA-3D training");
each episode's memory starts at zero, is detached after every chunk and kept until its next.
The stage ends with the last epoch's last visit, the phases still mixed (spill-over visits, cut
there). ``epoch_mean`` is over the steps of the last epoch's visits.
The recipe (``train.recipe``, training/recipe.py; fixed in stage 1 and stored in the spec)
sets which backbone weights learn, the learning rates, warm-up, schedule, epochs and batch.
Ablations (``train.ablation``, fixed in stage 1 and stored in the checkpoint's spec): without
persistent memory there is no L_write, without geometry fusion no L_shape; without reasoning
or temporal memory every loss stays, on the empty-reasoning targets or with h_k = 0.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import torch
import torch.nn.functional as F
from dvclive import Live
from torch import Tensor
from torch.utils.data import DataLoader

from schemas.atomic import sha256_tree
from training.checkpoint import load_checkpoint, save_checkpoint
from training.chunks import Chunk, ChunkBuilder, StageChunks, interleaved_steps, state_flips
from training.config import LossWeightParams, RecipeParams, TrainParams
from training.dataset import EndoCausalDataset
from training.device import resolve_device, seed_everything
from training.errors import TrainingError
from training.memory import LESIONS, MemoryState
from training.model import StenoVLA3D
from training.pointmap_encoder import load_encoder
from training.prompting import check_token_budget
from training.recipe import resolve_recipe
from training.spec import ModelSpec, read_spec

LOSSES = ("lm", "lesion", "write", "report", "shape")


def write_pos_weight(dataset: EndoCausalDataset) -> Tensor:
    """Per class, negatives / positives of the write label over the stride decisions (1 without positives)."""
    stride = [d for d in dataset.decisions if not d.is_transition]
    positives = torch.tensor([sum(getattr(d, f"write_{c}") for d in stride) for c in LESIONS], dtype=torch.float)
    return torch.where(positives > 0, (len(stride) - positives) / positives.clamp_min(1), torch.ones(3))


def chunk_losses(
    model: StenoVLA3D,
    chunk: Chunk,
    states: dict[int, MemoryState],
    weights: LossWeightParams,
    pos_weight: Tensor,
    memory_trains_backbone: bool = True,
) -> tuple[dict[str, Tensor], dict[int, MemoryState]]:
    """The weighted total and each loss present in ``chunk``, and each segment's memory after its
    stride decisions (``states``: each episode's memory before, by segment key; zeros where absent;
    ``memory_trains_backbone``: the recipe's switch, see ``StenoVLA3D.decision_pass``).

    The episodes' memories step side by side: the t-th stride decision of every segment that has one at once."""
    device = pos_weight.device
    geometry, review = chunk.geometry.to(device), chunk.review.to(device)
    z_g = model.geometry(chunk.clips, geometry)
    out = model.decision_pass(chunk.encoded.to(device), z_g, geometry, memory_trains_backbone)
    assert out.lm_loss is not None
    losses = {"lm": (out.lm_loss * review).mean()}
    zeros = MemoryState.zeros(1, model.spec.heads.memory_dim, device)
    state = MemoryState.cat([states.get(segment.key, zeros) for segment in chunk.segments])
    memory = [[r for r in segment.rows if chunk.memory_rows[r]] for segment in chunk.segments]
    rows: list[int] = []
    lesion_logits, write_logits = [], []
    for t in range(max(map(len, memory), default=0)):
        active = [i for i, segment_rows in enumerate(memory) if t < len(segment_rows)]
        index = torch.tensor(active, device=device)
        step = model.memory.step(out.features[[memory[i][t] for i in active]], state.take(index))
        state = state.put(index, step.state)
        rows += [memory[i][t] for i in active]
        lesion_logits.append(step.lesion_logits)
        if step.write_logits is not None:
            write_logits.append(step.write_logits)
    if rows:
        review_rows = review[rows]
        lesion = F.binary_cross_entropy_with_logits(
            torch.cat(lesion_logits), chunk.lesion.to(device)[rows], reduction="none"
        )
        losses["lesion"] = (lesion.mean(1) * review_rows).mean()
        if write_logits:
            write = F.binary_cross_entropy_with_logits(
                torch.cat(write_logits), chunk.write.to(device)[rows], pos_weight=pos_weight, reduction="none"
            )
            losses["write"] = (write.mean(1) * review_rows).mean()
    if model.shape is not None and geometry.any():
        losses["shape"] = F.cross_entropy(model.shape(z_g[geometry]), chunk.shape.to(device)[geometry])
    ends = [i for i, segment in enumerate(chunk.segments) if segment.episode_end]
    if ends:
        index = torch.tensor(ends, device=device)
        losses["report"] = F.binary_cross_entropy_with_logits(
            model.report(state.take(index)), chunk.report.to(device)[index]
        )
    losses["total"] = sum(getattr(weights, name) * value for name, value in losses.items())
    return losses, {segment.key: state.row(i) for i, segment in enumerate(chunk.segments)}


def optimiser_and_schedule(
    groups: dict[str, list[torch.nn.Parameter]], recipe: RecipeParams, weight_decay: float, steps: int, stage: int
) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.LambdaLR]:
    """AdamW over the non-empty parameter groups at the recipe's rates for ``stage``, with its
    warm-up and schedule over ``steps``."""
    rates = recipe.rates(stage)
    optimiser = torch.optim.AdamW(
        [{"params": ps, "lr": rates[name]} for name, ps in groups.items() if ps], weight_decay=weight_decay
    )

    def factor(step: int) -> float:
        if step < recipe.warmup_steps:
            return (step + 1) / recipe.warmup_steps
        if recipe.schedule == "constant":
            return 1.0
        done = (step - recipe.warmup_steps) / max(1, steps - recipe.warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, done)))

    return optimiser, torch.optim.lr_scheduler.LambdaLR(optimiser, factor)


def optimiser_step(
    total: Tensor,
    trained: list[torch.nn.Parameter],
    optimiser: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    grad_clip: float,
) -> None:
    """One step on ``total``: gradients, the global norm clipped to ``grad_clip``, the update, the schedule."""
    optimiser.zero_grad()
    total.backward()
    torch.nn.utils.clip_grad_norm_(trained, grad_clip)
    optimiser.step()
    schedule.step()


def _identity(chunk: Chunk) -> Chunk:
    return chunk


def train_stage(
    params: TrainParams,
    stage: int,
    data: Path,
    out: Path,
    metrics: Path,
    encoder_dir: Path | None = None,
    init: Path | None = None,
    frame_cache: Path | None = None,
) -> dict[str, float]:
    """Stage 1 (new LoRA and modules around the frozen f_psi in ``encoder_dir``) or stage 2 (from ``init``).

    The loader reads the training split's frames from a ``FrameCache`` in ``frame_cache``
    (built there on first use and reused while the dataset is unchanged; None: a temporary
    directory for this run)."""
    with contextlib.ExitStack() as stack:
        if frame_cache is None:
            frame_cache = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="endocausal-frame-cache-")))
        return _train_stage(params, stage, data, out, metrics, encoder_dir, init, frame_cache)


def _train_stage(
    params: TrainParams,
    stage: int,
    data: Path,
    out: Path,
    metrics: Path,
    encoder_dir: Path | None,
    init: Path | None,
    frame_cache: Path,
) -> dict[str, float]:
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    seed_everything(params.seed + stage)
    device = resolve_device(params.device)
    settings = params.stage1 if stage == 1 else params.stage2
    recipe_name, recipe = resolve_recipe(params)
    if stage == 1:
        if encoder_dir is None:
            raise TrainingError("stage 1 needs the pretrained point-map encoder (--pointmap)")
        encoder, encoder_params = load_encoder(encoder_dir)
        spec = ModelSpec(
            backbone=params.backbone,
            lora=params.lora,
            prompt=params.prompt,
            pointmap=encoder_params,
            heads=params.heads,
            controller_state=settings.controller_state,
            ablation=params.ablation,
            recipe=recipe_name,
            backbone_trained=recipe.backbone_trainable,
        )
        model = StenoVLA3D.build(spec, encoder)
    else:
        if init is None:
            raise TrainingError("stage 2 continues from the stage 1 checkpoint (--init)")
        spec = read_spec(init).model_copy(update={"controller_state": settings.controller_state})
        if spec.ablation != params.ablation:
            raise TrainingError(
                f"train.ablation {params.ablation.model_dump()} differs from the stage 1 checkpoint's "
                f"{spec.ablation.model_dump()}: an ablation is trained from stage 1"
            )
        if spec.recipe != recipe_name:
            raise TrainingError(
                f"train.recipe resolves to {recipe_name!r}, the stage 1 checkpoint was trained by {spec.recipe!r}: "
                "a recipe is trained from stage 1"
            )
        model = load_checkpoint(init, spec, trainable=True)
    model.to(device).train()
    dataset = EndoCausalDataset(
        data, "train", history=spec.prompt.history, image_size=spec.prompt.image_size, frame_cache=frame_cache
    )
    check_token_budget(model.processor.tokenizer, dataset.decisions, params.decode.max_new_tokens)
    builder = ChunkBuilder(
        model.processor, spec.prompt, spec.controller_state, settings.token_weights, params.loss.review, spec.ablation
    )
    groups = model.parameter_groups()
    trained = [p for group in groups.values() for p in group]
    pos_weight = write_pos_weight(dataset).to(device)
    chunks = dataset.episode_chunks(params.chunk_length, settings.transitions)
    generator = torch.Generator().manual_seed(params.seed + stage)
    epochs = recipe.epochs(stage)
    # one geometry-dropout draw per epoch, and one for the spill-over visits (interleaved_steps)
    dropped = [torch.rand(len(dataset), generator=generator) < params.geometry_dropout for _ in range(epochs + 1)]
    steps = interleaved_steps(chunks, epochs, recipe.open_episodes, recipe.episodes_per_step, generator)
    flipped = state_flips(dataset, settings.state_flip, epochs + 1, generator)
    optimiser, schedule = optimiser_and_schedule(groups, recipe, params.optimizer.weight_decay, len(steps), stage)
    loader = DataLoader(
        StageChunks(dataset, steps, dropped, builder, flipped),
        batch_size=None,
        num_workers=params.loader_workers,
        collate_fn=_identity,
    )
    sums: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))  # by the step's epoch
    states: dict[int, MemoryState] = {}  # each visit under way: its memory after its last chunk
    with Live(str(metrics), save_dvc_exp=False, dvcyaml=None) as live:
        for plan, chunk in zip(steps, loader, strict=True):
            losses, after = chunk_losses(model, chunk, states, params.loss, pos_weight, recipe.memory_trains_backbone)
            optimiser_step(losses["total"], trained, optimiser, schedule, params.optimizer.grad_clip)
            for segment in chunk.segments:  # memory detached between chunks, reset between episodes
                if segment.episode_end:
                    states.pop(segment.key, None)
                else:
                    states[segment.key] = after[segment.key].detach()
            epoch = min(min(e for _, e, _, _ in plan), epochs - 1)  # a spill-over visit counts in the last epoch
            for name, value in losses.items():
                live.log_metric(f"loss/{name}", value.item())
                sums[epoch][name].append(value.item())
            live.next_step()
        means = {name: sum(values) / len(values) for name, values in sums[max(sums)].items()}
        live.summary["epoch_mean"] = {**means, "epoch": max(sums) + 1}
    notes = {
        "stage": stage,
        "recipe": {"name": recipe_name, **recipe.model_dump()},
        "epochs": epochs,
        "steps": live.step,
        "epoch_mean": means,
        "backbone_sha256": sha256_tree(spec.backbone.checkpoint),
    }
    save_checkpoint(model, out, notes)
    return means
