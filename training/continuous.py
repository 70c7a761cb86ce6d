"""The continuous-action baseline: the paper's treatment of pi0.5 on this project's data.

A small CNN (``MotorRegressor``) regresses the canonical four-motor command
``(yaw, pitch, axial_a, axial_b)`` of each stride decision's labelled motion action from the
frames StenoVLA-3D sees (``train.prompt``: the history and the current frame, stacked on the
channel axis); no language, geometry or memory. Its vector becomes a discrete action by the one
rule (:mod:`pipeline.rules.continuous_action`): ``stop`` below the deadband tau, else the
nearest canonical command by cosine. Tau is the candidate (``train.continuous.deadbands``)
that maps the validation split's predictions to their labels most often (the training split's
when the validation split has no decision).

As a runtime ``Policy`` it answers ``<motion_action>...</motion_action>`` alone, so open-loop
evaluation scores its Action (Semantic ``--``; the other fields count as missing) and its
report is empty (no memory heads).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from pipeline.rules.continuous_action import choose_deadband, nearest_actions
from pipeline.rules.motor_command import motor_command
from pipeline.runtime.policy import Observation, PolicyDecision
from schemas.atomic import atomic_path
from schemas.split import SplitDecision
from schemas.vocab import LesionClass, MotionAction, Split
from training.config import ContinuousParams, PromptParams
from training.dataset import EndoCausalDataset
from training.errors import TrainingError
from training.frames import decision_frames

SPEC_FILE = "continuous.json"
WEIGHTS_FILE = "weights.safetensors"


class ContinuousSpec(BaseModel):
    """What rebuilds a trained regressor and its action mapping (the checkpoint's continuous.json)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    prompt: PromptParams
    channels: tuple[int, ...]
    tau: float  # the deadband
    tau_split: Split  # the split tau was chosen on


class MotorRegressor(nn.Module):
    """(B, 3 (history + 1), H, W) uint8 frames -> (B, 4) motor command."""

    def __init__(self, history: int, channels: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = 3 * (history + 1)
        for out in channels:
            layers += [nn.Conv2d(width, out, 3, stride=2, padding=1), nn.BatchNorm2d(out), nn.ReLU()]
            width = out
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.head = nn.Linear(width, 4)

    def forward(self, frames: Tensor) -> Tensor:
        return self.head(self.features(frames.float() / 255.0))


def _stride_decisions(dataset: EndoCausalDataset) -> list[SplitDecision]:
    return sorted((d for d in dataset.decisions if not d.is_transition), key=lambda d: (d.episode_id, d.frame_index))


def decision_inputs(dataset: EndoCausalDataset, prompt: PromptParams) -> tuple[Tensor, Tensor, list[MotionAction]]:
    """Every stride decision of the split (augmented variants included): frames (N, 3 (history + 1), H, W)
    uint8, target commands (N, 4) and the labelled actions; each frame read once."""
    rendered: dict[tuple[str, int], np.ndarray] = {}

    def frame(d: SplitDecision, index: int) -> np.ndarray:
        if (d.episode_id, index) not in rendered:
            rendered[d.episode_id, index] = dataset.frame(d, index)
        return rendered[d.episode_id, index]

    decisions = _stride_decisions(dataset)
    prompt_shape = (prompt.history, prompt.image_size)
    frames = [
        decision_frames(frame(d, d.frame_index), [frame(d, f) for f in dataset.history_frames(d)], *prompt_shape)
        for d in decisions
    ]
    labels = [d.motion_action for d in decisions]
    targets = torch.tensor([motor_command(a) for a in labels], dtype=torch.float32)
    if not frames:
        return torch.zeros(0, 3 * (prompt.history + 1), *prompt.image_size, dtype=torch.uint8), targets, labels
    return torch.stack(frames).flatten(1, 2), targets, labels


@dataclass
class ContinuousRun:
    model: MotorRegressor
    spec: ContinuousSpec
    metrics: dict[str, Any]


def _predict(model: MotorRegressor, frames: Tensor, batch_size: int) -> np.ndarray:
    model.eval()
    with torch.no_grad():
        return torch.cat([model(frames[i : i + batch_size]) for i in range(0, len(frames), batch_size)]).numpy()


def train_continuous(root: Path, prompt: PromptParams, params: ContinuousParams, seed: int) -> ContinuousRun:
    """Fit the regressor on the training split's stride decisions (MSE to the labelled action's
    canonical command), then choose tau on the validation split."""
    train = EndoCausalDataset(root, Split.TRAIN, history=prompt.history)
    frames, targets, labels = decision_inputs(train, prompt)
    if not len(frames):
        raise TrainingError(f"{root}: the train split has no stride decision to fit the continuous baseline on")
    torch.manual_seed(seed)
    model = MotorRegressor(prompt.history, params.channels)
    optimiser = torch.optim.Adam(model.parameters(), lr=params.lr)
    order = torch.Generator().manual_seed(seed)
    epoch_losses = []
    for _ in range(params.epochs):
        model.train()
        total = 0.0
        for batch in torch.randperm(len(frames), generator=order).split(params.batch_size):
            loss = nn.functional.mse_loss(model(frames[batch]), targets[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
        epoch_losses.append(round(total / len(frames), 6))
    val = EndoCausalDataset(root, Split.VAL, history=prompt.history)
    tau_split = Split.VAL if _stride_decisions(val) else Split.TRAIN
    if tau_split is Split.VAL:
        frames, _, labels = decision_inputs(val, prompt)
    predicted = _predict(model, frames, params.batch_size)
    tau = choose_deadband(predicted, labels, params.deadbands)
    action = 100 * float(np.mean([a is b for a, b in zip(nearest_actions(predicted, tau), labels)]))
    spec = ContinuousSpec(prompt=prompt, channels=params.channels, tau=tau, tau_split=tau_split)
    metrics = {
        "loss": {"mse": epoch_losses[-1]},
        "epoch_mean": {"mse": epoch_losses},
        "tau": tau,
        "tau_split": tau_split.value,
        f"{tau_split.value}_action": round(action, 2),
        "decisions": {"train": len(targets), tau_split.value: len(labels)},
    }
    return ContinuousRun(model, spec, metrics)


def save_continuous(run: ContinuousRun, directory: Path) -> Path:
    """The checkpoint directory (replaced atomically): continuous.json and the weights."""
    with atomic_path(directory) as tmp:
        tmp.mkdir(parents=True)
        (tmp / SPEC_FILE).write_text(run.spec.model_dump_json(indent=2) + "\n")
        save_file({k: v.contiguous() for k, v in run.model.state_dict().items()}, str(tmp / WEIGHTS_FILE))
    return directory


def is_continuous(directory: Path) -> bool:
    """Whether ``directory`` holds a continuous-baseline checkpoint (not a StenoVLA-3D one)."""
    return (directory / SPEC_FILE).is_file()


class ContinuousPolicy:
    """The regressor behind the runtime's ``Policy`` interface: one motion action per decision."""

    name = "continuous"

    def __init__(self, model: MotorRegressor, spec: ContinuousSpec) -> None:
        self.model, self.spec = model.eval(), spec
        self.history = spec.prompt.history

    @classmethod
    def from_checkpoint(cls, directory: Path) -> ContinuousPolicy:
        try:
            spec = ContinuousSpec.model_validate(json.loads((directory / SPEC_FILE).read_text()))
            model = MotorRegressor(spec.prompt.history, spec.channels)
            model.load_state_dict(load_file(str(directory / WEIGHTS_FILE)))
        except (OSError, ValueError, RuntimeError) as exc:
            raise TrainingError(f"{directory}: not a readable continuous-baseline checkpoint: {exc}") from exc
        return cls(model, spec)

    def reset(self) -> None:
        """Nothing to clear: the regressor has no memory."""

    @torch.no_grad()
    def decide(self, observation: Observation) -> PolicyDecision:
        prompt = self.spec.prompt
        frames = decision_frames(observation.image, observation.history, prompt.history, prompt.image_size)
        command = self.model(frames.flatten(0, 1)[None]).numpy()
        (action,) = nearest_actions(command, self.spec.tau)
        return PolicyDecision(f"<motion_action>{action.value}</motion_action>", {c: 0.0 for c in LesionClass})
