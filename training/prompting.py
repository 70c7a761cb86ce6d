"""Prompts and targets: chat messages of one decision -> the backbone's inputs, target tokens masked.

The user turn shows the history frames (oldest first) and the current frame, then the
instruction, the reconstruction controller state (when the stage feeds it) and the
geometry flag. The assistant turn is ``format_output`` of the labels, ``o_k`` replaced by
``not observable`` when geometry is not used (always, without geometry fusion) and the
reasoning left empty without reasoning supervision (``train.ablation.reasoning``; still six
tags in order), followed by the end-of-turn token.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor
from transformers import PreTrainedTokenizerBase, ProcessorMixin

from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.rules.reasoning import lesion_clauses
from schemas.records import Decision
from schemas.vocab import (
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    ReconstructionState,
    SafetyConstraint,
)
from training.config import TokenWeightParams
from training.errors import TrainingError

IGNORE = -100


def prompt_text(instruction: str, history: int, state: ReconstructionState | None, geometry: bool) -> str:
    """The user turn's text after its ``history + 1`` images."""
    lines = [instruction, f"Images: the {history} previous decision frames, oldest first, then the current frame."]
    if state is not None:
        lines.append(f"Reconstruction state: {state.value}")
    lines.append(f"Geometry: {'available' if geometry else 'unavailable'}")
    return "\n".join(lines)


def chat_text(processor: ProcessorMixin, text: str, images: int) -> str:
    """The chat template applied to one user turn holding ``images`` images and ``text``, ready for generation."""
    content = [{"type": "image"}] * images + [{"type": "text", "text": text}]
    return processor.apply_chat_template(
        [{"role": "user", "content": content}], add_generation_prompt=True, tokenize=False
    )


def decision_output(sample: dict, geometry: bool, reasoning: bool = True) -> DecisionOutput:
    """The six target fields of a loader sample; ``o_k`` is ``not observable`` when geometry is not used.

    Without ``reasoning`` the trace is empty: ``<reasoning></reasoning>``.
    """
    shape = list(OpeningShape)[sample["opening_shape"]] if geometry else OpeningShape.NOT_OBSERVABLE
    return DecisionOutput(
        reasoning=sample["reasoning"] if reasoning else "",
        navigation_state=list(NavigationState)[sample["navigation_state"]],
        safety_constraint=list(SafetyConstraint)[sample["safety_constraint"]],
        opening_shape=shape,
        motion_action=list(MotionAction)[sample["motion_action"]],
        reconstruction_action=list(ReconstructionAction)[sample["reconstruction_action"]],
    )


@dataclass(frozen=True)
class Target:
    """Target token ids (end-of-turn included) and each token's loss weight."""

    ids: list[int]
    weights: list[float]


def target_tokens(processor: ProcessorMixin, output: DecisionOutput, weights: TokenWeightParams) -> Target:
    """Tokenise ``format_output(output)``; tokens of the motion and reconstruction values and of
    the reasoning's lesion clauses get their weights."""
    text = format_output(output)
    encoded = processor.tokenizer(text, add_special_tokens=False, return_offsets_mapping=True)
    recon = weights.no_change if output.reconstruction_action is ReconstructionAction.NO_CHANGE else weights.activate
    spans = [(_value_span(text, "motion_action"), weights.motion), (_value_span(text, "reconstruction_action"), recon)]
    lesions = lesion_clauses(output.reasoning)
    if lesions is not None:
        offset = _value_span(text, "reasoning")[0]
        spans.append(((offset + lesions[0], offset + lesions[1]), weights.lesion))
    token_weights = [
        next((w for (lo, hi), w in spans if start < hi and end > lo), 1.0) for start, end in encoded["offset_mapping"]
    ]
    return Target(ids=[*encoded["input_ids"], processor.tokenizer.eos_token_id], weights=[*token_weights, 1.0])


def _value_span(text: str, tag: str) -> tuple[int, int]:
    start = text.index(f"<{tag}>") + len(tag) + 2
    return start, text.index(f"</{tag}>", start)


@dataclass
class Encoded:
    """A right-padded batch: the backbone's keyword arguments, and per row the prompt length and targets."""

    inputs: dict[str, Tensor]
    prompt_lengths: Tensor
    labels: Tensor | None = None  # (B, L) target ids at their positions, IGNORE elsewhere
    token_weights: Tensor | None = None  # (B, L)

    def to(self, device: torch.device) -> Encoded:
        move = {name: value.to(device) for name, value in self.inputs.items()}
        return Encoded(
            move,
            self.prompt_lengths.to(device),
            None if self.labels is None else self.labels.to(device),
            None if self.token_weights is None else self.token_weights.to(device),
        )

    def left_padded(self) -> Encoded:
        """The prompts with their padding moved to the left (what batched generation needs), no targets."""
        mask = self.inputs["attention_mask"]
        width = mask.shape[1]
        shift = width - self.prompt_lengths
        order = (torch.arange(width, device=mask.device)[None] - shift[:, None]) % width
        moved = {name: self.inputs[name] for name in ("pixel_values", "image_grid_thw")}
        for name in ("input_ids", "attention_mask", "mm_token_type_ids"):
            moved[name] = torch.gather(self.inputs[name], 1, order)
        return Encoded(moved, self.prompt_lengths)


def encode(
    processor: ProcessorMixin,
    texts: Sequence[str],
    images: Sequence[Tensor],
    targets: Sequence[Target] | None = None,
) -> Encoded:
    """Tokenise the chat ``texts`` with their ``images`` (flat, in order) and append ``targets`` after each prompt."""
    batch = processor(text=list(texts), images=list(images), return_tensors="pt", padding=True, padding_side="right")
    lengths = batch["attention_mask"].sum(dim=1)
    inputs = {name: batch[name] for name in ("input_ids", "attention_mask", "mm_token_type_ids", "pixel_values")}
    inputs["image_grid_thw"] = batch["image_grid_thw"]
    if targets is None:
        return Encoded(inputs, lengths)
    rows = len(texts)
    width = max(int(n) + len(t.ids) for n, t in zip(lengths, targets))
    ids = torch.full((rows, width), processor.tokenizer.pad_token_id, dtype=torch.long)
    mask, kinds = torch.zeros_like(ids), torch.zeros_like(ids)
    labels, weights = torch.full_like(ids, IGNORE), torch.zeros(rows, width)
    for i, (n, target) in enumerate(zip(lengths.tolist(), targets)):
        end = n + len(target.ids)
        ids[i, :n], ids[i, n:end] = batch["input_ids"][i, :n], torch.tensor(target.ids)
        kinds[i, :n] = batch["mm_token_type_ids"][i, :n]
        mask[i, :end] = 1
        labels[i, n:end] = torch.tensor(target.ids)
        weights[i, n:end] = torch.tensor(target.weights)
    inputs.update(input_ids=ids, attention_mask=mask, mm_token_type_ids=kinds)
    return Encoded(inputs, lengths, labels, weights)


def target_texts(d: Decision) -> list[str]:
    """The decision's target texts as training can ask for them: with its opening shape and with
    ``not observable`` (geometry dropout), once each when they are the same."""
    return [
        format_output(
            DecisionOutput(
                d.reasoning, d.navigation_state, d.safety_constraint, shape, d.motion_action, d.reconstruction_action
            )
        )
        for shape in dict.fromkeys((d.opening_shape, OpeningShape.NOT_OBSERVABLE))
    ]


def check_token_budget(tokenizer: PreTrainedTokenizerBase, decisions: Iterable[Decision], max_new_tokens: int) -> int:
    """The longest target's token count (end-of-turn included); a ``TrainingError`` naming the
    episode and step of the first target longer than ``max_new_tokens``, which greedy decoding
    (``train.decode.max_new_tokens``) could never finish. Each of :func:`target_texts` is checked."""
    longest = 0
    for d in decisions:
        for text in target_texts(d):
            count = len(tokenizer(text, add_special_tokens=False)["input_ids"]) + 1
            if count > max_new_tokens:
                raise TrainingError(
                    f"episode {d.episode_id}, step {d.step} (frame {d.frame_index}): the target is {count} tokens "
                    f"of the backbone's tokenizer, over train.decode.max_new_tokens = {max_new_tokens}"
                )
            longest = max(longest, count)
    return longest
