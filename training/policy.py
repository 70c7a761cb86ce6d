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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from pipeline.runtime.policy import Observation, PolicyDecision
from training.checkpoint import load_checkpoint
from training.config import DecodeParams, TrainParams
from training.device import resolve_device
from training.frames import decision_frames
from training.memory import LESIONS, MemoryState
from training.model import StenoVLA3D
from training.prompting import Encoded, chat_text, encode, prompt_text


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
        """The model saved by a training stage in ``directory``, on ``train.device``, decoding by
        ``train.decode``, with its LoRA merged into the backbone (inference only).

        Without ``train``: the defaults of ``TrainParams`` (device auto, greedy, constrained, 192 new tokens, KV cache).
        """
        train = train if train is not None else TrainParams()
        model = load_checkpoint(directory, device=resolve_device(train.device))
        return cls(model.merge_lora(), train.decode)

    @property
    def history(self) -> int:
        """Previous decision frames the prompt shows (the runtime passes at most this many)."""
        return self.model.spec.prompt.history

    def reset(self) -> None:
        """Clear every slot's memory: a new episode (or a new set of episodes decided in lockstep)."""
        self.slots: dict[int, Slot] = {}

    def _slot(self, key: int) -> Slot:
        if key not in self.slots:
            self.slots[key] = Slot(MemoryState.zeros(1, self.model.spec.heads.memory_dim, self.device))
        return self.slots[key]

    @property
    def state(self) -> MemoryState:
        """The memory after the last ``decide`` (slot 0)."""
        return self._slot(0).state

    @property
    def last_opening_shape_logits(self) -> Tensor | None:
        """(5,) over OPENING_SHAPE_CLASSES after the last ``decide``; None without geometry."""
        return self._slot(0).opening_shape_logits

    @property
    def last_new_tokens(self) -> int:
        return self._slot(0).new_tokens

    def inputs(self, observations: Sequence[Observation]) -> tuple[Encoded, Tensor, Tensor]:
        """The encoded prompts (right-padded), z_g (B, 256) and v_g (B,) of ``observations``."""
        spec, prompt = self.model.spec, self.model.spec.prompt
        texts, images, clips, available = [], [], [], []
        for observation in observations:
            images.extend(decision_frames(observation.image, observation.history, prompt.history, prompt.image_size))
            geometry = spec.ablation.geometry_fusion and observation.geometry_available and observation.clip is not None
            state = observation.reconstruction_state if spec.controller_state else None
            text = prompt_text(observation.instruction, prompt.history, state, geometry)
            texts.append(chat_text(self.model.processor, text, prompt.history + 1))
            available.append(geometry)
            if geometry:
                clips.append(torch.from_numpy(observation.clip))
        encoded = encode(self.model.processor, texts, images)
        mask = torch.tensor(available, device=self.device)
        stacked = torch.stack(clips) if clips else torch.zeros(0)
        return encoded.to(self.device), self.model.geometry(stacked, mask), mask

    def decide(self, observation: Observation) -> PolicyDecision:
        return self.decide_batch({0: observation})[0]

    @torch.inference_mode()
    def decide_batch(self, observations: Mapping[int, Observation]) -> dict[int, PolicyDecision]:
        """One decision per slot (an episode's key), the prompts through the model as one batch;
        each slot keeps its own memory, zeros at its first decision after ``reset``. Greedy
        decoding gives each row the text it gets alone (up to float rounding of the padded batch).
        Inference mode, not only no-grad: a decision never trains, and torch's per-operation
        bookkeeping of the token-by-token decode took a fifth of its time on the CPU."""
        keys = list(observations)
        encoded, z_g, available = self.inputs([observations[key] for key in keys])
        out = self.model.decision_pass(encoded, z_g, available)
        slots = [self._slot(key) for key in keys]
        state = self.model.memory.step(out.features, MemoryState.cat([slot.state for slot in slots])).state
        probabilities = torch.sigmoid(self.model.report(state)).tolist()
        shape = self.model.shape(z_g) if self.model.shape is not None else None
        ids = self.model.generate(encoded, out.residual, self.decode, self.min_new_tokens)
        tokenizer = self.model.processor.tokenizer
        decisions = {}
        for row, (key, slot) in enumerate(zip(keys, slots)):
            slot.state = state.row(row)
            slot.opening_shape_logits = shape[row] if shape is not None and bool(available[row]) else None
            tokens = ids[row].tolist()
            eos = tokenizer.eos_token_id
            slot.new_tokens = tokens.index(eos) + 1 if eos in tokens else len(tokens)  # the batch pads after it
            text = tokenizer.decode(tokens[: slot.new_tokens], skip_special_tokens=True)
            decisions[key] = PolicyDecision(text=text, report_probabilities=dict(zip(LESIONS, probabilities[row])))
        return decisions


@dataclass
class Slot:
    """One episode's memory and what its last decision left, in a policy deciding several at once."""

    state: MemoryState
    opening_shape_logits: Tensor | None = None
    new_tokens: int = 0
