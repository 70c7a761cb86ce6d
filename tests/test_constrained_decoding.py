"""Constrained decoding (train.decode.constrained): whatever the logits, only well-formed
six-field outputs within the token budget, with the project's tiny tokenizer and with a
byte-level BPE whose merges know nothing of the format (as a real vocabulary's)."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.rules.output_format import (
    DecisionOutput,
    format_output,
    output_pattern,
    parse_output,
    shortest_completion,
)
from schemas.vocab import MotionAction, NavigationState, OpeningShape, ReconstructionAction, SafetyConstraint
from training.constrained import SixFieldConstraint, completion_tokens, tokenizer_data
from training.errors import TrainingError
from training.tiny_backbone import train_tokenizer

ROOT = Path(__file__).resolve().parents[1]
OUTPUTS = st.builds(
    DecisionOutput,
    reasoning=st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126, exclude_characters="<"), max_size=80),
    navigation_state=st.sampled_from(NavigationState),
    safety_constraint=st.sampled_from(SafetyConstraint),
    opening_shape=st.sampled_from(OpeningShape),
    motion_action=st.sampled_from(MotionAction),
    reconstruction_action=st.sampled_from(ReconstructionAction),
)
TARGET = DecisionOutput(
    "Lumen centred (offset +0, -20 px); forward.",
    NavigationState.EXPLORE_LUMEN,
    SafetyConstraint.NONE,
    OpeningShape.NOT_OBSERVABLE,
    MotionAction.FORWARD,
    ReconstructionAction.NO_CHANGE,
)


@cache
def _tokenizer(kind: str):
    """``tiny``: merges learnt on the outputs themselves (the project's tiny backbone); ``prose``:
    merges learnt on English prose (this README), so every tag takes several tokens."""
    if kind == "tiny":
        corpus = [format_output(TARGET)] + [f"<{v}>{v}</{v}>" for e in (MotionAction, NavigationState) for v in e]
        tokenizer = train_tokenizer(corpus, 1024)
    else:
        tokenizer = train_tokenizer((ROOT / "README.md").read_text().split("\n\n"), 4096)
    return tokenizer, tokenizer_data(tokenizer)


def _decode(kind: str, budget: int, seed: int) -> tuple[str, int]:
    """Greedy decoding under the constraint with random logits: (text, tokens emitted)."""
    tokenizer, data = _tokenizer(kind)
    constraint = SixFieldConstraint(tokenizer, data, budget)
    generator = torch.Generator().manual_seed(seed)
    ids = torch.zeros(1, 3, dtype=torch.long)  # a stand-in prompt
    for _ in range(budget):
        scores = constraint(ids, torch.randn(1, len(tokenizer), generator=generator))
        token = int(scores[0].argmax())
        ids = torch.cat([ids, torch.tensor([[token]])], dim=1)
        if token == tokenizer.eos_token_id:
            break
    new = ids[0, 3:].tolist()
    assert new[-1] == tokenizer.eos_token_id, "the output ends within the budget"
    return tokenizer.decode(new[:-1]), len(new)


@pytest.mark.parametrize("kind", ["tiny", "prose"])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), slack=st.sampled_from([0, 1, 30, 192]))
def test_random_logits_only_give_well_formed_outputs(kind, seed, slack):
    """From the least budget that holds an output (the shortest one's tokens) to the spec's and more."""
    tokenizer, data = _tokenizer(kind)
    budget = len(tokenizer(shortest_completion(""), add_special_tokens=False)["input_ids"]) + 1 + slack
    text, emitted = _decode(kind, budget, seed)
    assert emitted <= budget
    assert re.fullmatch(output_pattern(), text), text
    parsed = parse_output(text)
    assert parsed.valid, parsed.problems


def test_a_budget_too_small_for_any_output_is_refused():
    tokenizer, data = _tokenizer("prose")
    with pytest.raises(TrainingError, match="max_new_tokens = 8"):
        SixFieldConstraint(tokenizer, data, 8)


@settings(max_examples=60, deadline=None)
@given(output=OUTPUTS, cut=st.floats(0, 1))
def test_every_prefix_of_an_output_completes_to_a_well_formed_one(output, cut):
    text = format_output(output)
    assert re.fullmatch(output_pattern(), text)
    prefix = text[: int(cut * len(text))]
    completion = shortest_completion(prefix)
    assert completion is not None and parse_output(prefix + completion).valid
    assert shortest_completion(text) == ""


@pytest.mark.parametrize("kind", ["tiny", "prose"])
@settings(max_examples=40, deadline=None)
@given(output=OUTPUTS, cut=st.floats(0, 1))
def test_no_prefix_needs_more_tokens_than_the_longest_completion(kind, output, cut):
    """The bound below which the budget guard runs holds for every prefix of every output."""
    tokenizer, data = _tokenizer(kind)
    text = format_output(output)
    completion = shortest_completion(text[: int(cut * len(text))])
    assert completion is not None and completion_tokens(tokenizer, completion) <= data.longest_completion


@pytest.mark.parametrize(
    "prefix", ["<reasoning>a<b", "<reasoning></reasoning>\n<navigation_state>walk", "<motion_action>", "x"]
)
def test_text_outside_the_format_has_no_completion(prefix):
    assert shortest_completion(prefix) is None


def test_a_model_that_follows_the_format_is_left_alone():
    """Logits that spell a target token by token give exactly that target: the constraint only removes."""
    tokenizer, data = _tokenizer("prose")
    target = tokenizer(format_output(TARGET), add_special_tokens=False)["input_ids"] + [tokenizer.eos_token_id]
    constraint = SixFieldConstraint(tokenizer, data, 192)
    ids = torch.zeros(1, 3, dtype=torch.long)
    for token in target:
        logits = torch.zeros(1, len(tokenizer))
        logits[0, token] = 1.0
        assert int(constraint(ids, logits)[0].argmax()) == token
        ids = torch.cat([ids, torch.tensor([[token]])], dim=1)
