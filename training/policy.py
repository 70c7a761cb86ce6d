"""The trained StenoVLA-3D behind the runtime's ``Policy`` interface (pipeline/runtime/policy.py).

Each decision: one pass over the prompt gives H_0 (the gate), the residual and the memory
feature, so the GRU, the lesion slots, the presence scores and the report heads update;
then the LM decodes greedily (at most ``decode.max_new_tokens``) with the same residual on
its final-layer tokens. The memory never feeds the text, so this order gives exactly what
generating first and running the second prompt pass afterwards gives. The checkpoint's
``spec.ablation`` rebuilds an ablated model as trained: without geometry fusion a clip is
never used (the prompt says geometry is unavailable, v_g = 0, no shape logits).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from pipeline.runtime.policy import Observation, PolicyDecision
from training.checkpoint import load_checkpoint
from training.config import DecodeParams, TrainParams
from training.device import resolve_device
from training.frames import resize
from training.memory import LESIONS, MemoryState
from training.model import StenoVLA3D
from training.prompting import Encoded, chat_text, encode, pad_history, prompt_text


class StenoVLAPolicy:
    """``reset()`` clears the memory (a new episode); ``decide()`` answers one observation."""

    name = "stenovla3d"

    def __init__(self, model: StenoVLA3D, decode: DecodeParams, min_new_tokens: int = 0) -> None:
        self.model = model.eval()
        self.decode = decode
        self.min_new_tokens = min_new_tokens  # > 0 only to time a fixed decode length (random weights stop at once)
        self.device = next(model.report.parameters()).device
        self.reset()

    @classmethod
    def from_checkpoint(cls, directory: Path, train: TrainParams | None = None) -> StenoVLAPolicy:
        """The model saved by a training stage in ``directory``, on ``train.device``, decoding by ``train.decode``.

        Without ``train``: the defaults of ``TrainParams`` (device auto, greedy, constrained, 192 new tokens, KV cache).
        """
        train = train if train is not None else TrainParams()
        model = load_checkpoint(directory, device=resolve_device(train.device))
        return cls(model, train.decode)

    @property
    def history(self) -> int:
        """Previous decision frames the prompt shows (the runtime passes at most this many)."""
        return self.model.spec.prompt.history

    def reset(self) -> None:
        self.state = MemoryState.zeros(1, self.model.spec.heads.memory_dim, self.device)
        self.last_opening_shape_logits: Tensor | None = None  # (5,) over OPENING_SHAPE_CLASSES, None without geometry
        self.last_new_tokens = 0

    def inputs(self, observation: Observation) -> tuple[Encoded, Tensor, Tensor]:
        """The encoded prompt, z_g (1, 256) and v_g (1,) of ``observation``."""
        spec = self.model.spec
        current = torch.from_numpy(observation.image).permute(2, 0, 1)
        past = [torch.from_numpy(frame).permute(2, 0, 1) for frame in observation.history]
        frames = torch.stack([*pad_history(past, current, spec.prompt.history), current])
        frames = resize(frames, spec.prompt.image_size)
        geometry = spec.ablation.geometry_fusion and observation.geometry_available and observation.clip is not None
        state = observation.reconstruction_state if spec.controller_state else None
        text = prompt_text(observation.instruction, spec.prompt.history, state, geometry)
        encoded = encode(self.model.processor, [chat_text(self.model.processor, text, len(frames))], list(frames))
        available = torch.tensor([geometry], device=self.device)
        clips = torch.from_numpy(observation.clip)[None] if geometry else torch.zeros(0)
        return encoded.to(self.device), self.model.geometry(clips, available), available

    @torch.no_grad()
    def decide(self, observation: Observation) -> PolicyDecision:
        encoded, z_g, available = self.inputs(observation)
        out = self.model.decision_pass(encoded, z_g, available)
        self.state = self.model.memory.step(out.features, self.state).state
        probabilities = torch.sigmoid(self.model.report(self.state))[0].tolist()
        shape = self.model.shape
        self.last_opening_shape_logits = shape(z_g)[0] if shape is not None and bool(available) else None
        ids = self.model.generate(encoded, out.residual, self.decode, self.min_new_tokens)
        self.last_new_tokens = ids.shape[1]
        text = self.model.processor.tokenizer.decode(ids[0], skip_special_tokens=True)
        return PolicyDecision(text=text, report_probabilities=dict(zip(LESIONS, probabilities)))
