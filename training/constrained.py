"""Constrained greedy decoding of the six-field output (``train.decode.constrained``).

lm-format-enforcer walks the tokenizer's prefix tree with the format's regular expression
(:func:`pipeline.rules.output_format.output_pattern`): only tokens that keep the text a
prefix of a well-formed output may follow, the end-of-turn token only once it is whole.
That alone allows every spelling of the fixed tags, so a model can spend the token budget
(``max_new_tokens``, 192 in the spec) before the last tag closes. The budget guard here
makes validity hold by construction: before each greedy token it checks that the
tokenizer's own encoding of the shortest completion after it still fits the tokens left,
and otherwise emits that completion of the text so far (which fitted at the previous step).
While more tokens are left than the longest completion of any prefix takes (counted once
per tokenizer over every place a prefix can stop), every token passes that check, so it is
made only near the end of the budget.

lm-format-enforcer's transformers integration imports a module transformers 5 no longer
has, so the tokenizer data are built here from its documented parts.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import torch
from lmformatenforcer import RegexParser, TokenEnforcer
from lmformatenforcer.tokenenforcer import TokenEnforcerTokenizerData
from transformers import LogitsProcessor, PreTrainedTokenizerBase

from pipeline.rules.output_format import output_pattern, prefix_states, shortest_completion
from training.errors import TrainingError


@cache
def format_parser() -> RegexParser:
    """The format's character-level parser; compiling the regex takes a second or two, so once."""
    return RegexParser(output_pattern())


@dataclass(frozen=True)
class FormatTokens:
    """What the constraint needs of one tokenizer, built once per tokenizer (:func:`tokenizer_data`)."""

    enforcer: TokenEnforcerTokenizerData  # lm-format-enforcer's prefix tree of the vocabulary
    longest_completion: int  # tokens of the longest shortest-completion of any prefix, end-of-turn included


def completion_tokens(tokenizer: PreTrainedTokenizerBase, completion: str) -> int:
    """Tokens ``tokenizer`` spends on ``completion`` and the end-of-turn token after it."""
    return len(tokenizer(completion, add_special_tokens=False)["input_ids"]) + 1


def tokenizer_data(tokenizer: PreTrainedTokenizerBase) -> FormatTokens:
    """lm-format-enforcer's view of ``tokenizer`` and the budget that always holds a completion,
    so the per-token guard is needed only below it. A regular token whose text is the same
    after any other (a byte-level BPE's whole-character tokens, all of Qwen's ASCII ones) is
    marked a new word, so the enforcer reads its text as is instead of decoding the tokens
    since the last such token at every step."""
    special = set(tokenizer.all_special_ids)
    ids = [i for i in range(len(tokenizer)) if i not in special]
    texts = tokenizer.batch_decode([[i] for i in ids])
    probe = tokenizer("x", add_special_tokens=False)["input_ids"]
    after_probe = tokenizer.batch_decode([[*probe, i] for i in ids])
    head = tokenizer.decode(probe)
    regular = [
        (i, text, "\ufffd" not in text and joined == head + text) for i, text, joined in zip(ids, texts, after_probe)
    ]
    enforcer = TokenEnforcerTokenizerData(regular, tokenizer.decode, tokenizer.eos_token_id, False, len(tokenizer))
    completions = {shortest_completion(prefix) or "" for prefix in prefix_states()}
    return FormatTokens(enforcer, max(completion_tokens(tokenizer, c) for c in completions))


class SixFieldConstraint(LogitsProcessor):
    """Greedy over the allowed tokens, within ``max_new_tokens`` (the end-of-turn token included).

    One instance per ``generate`` call; each row of the batch keeps its own forced tail.
    """

    def __init__(self, tokenizer: PreTrainedTokenizerBase, data: FormatTokens, max_new_tokens: int):
        self.tokenizer, self.max_new_tokens = tokenizer, max_new_tokens
        self.longest_completion = data.longest_completion
        self.enforcer = TokenEnforcer(data.enforcer, format_parser())
        self.start: int | None = None
        self.forced: dict[int, list[int]] = {}
        self.costs: dict[str, int] = {}  # completion -> its tokens: rows in one field share completions
        shortest = self._cost("")
        if shortest > max_new_tokens:
            raise TrainingError(
                f"train.decode.max_new_tokens = {max_new_tokens} cannot hold the shortest well-formed output "
                f"({shortest} tokens of this tokenizer, the end-of-turn token included)"
            )

    def _cost(self, text: str) -> int:
        """Tokens of the shortest completion of ``text``, the end-of-turn token included."""
        completion = shortest_completion(text)
        if completion is None:
            raise TrainingError(f"constrained decoding left the format: {text!r}")
        if completion not in self.costs:
            self.costs[completion] = completion_tokens(self.tokenizer, completion)
        return self.costs[completion]

    def _completion(self, text: str) -> list[int]:
        completion = shortest_completion(text) or ""
        return [*self.tokenizer(completion, add_special_tokens=False)["input_ids"], self.tokenizer.eos_token_id]

    def next_token(self, row: int, generated: list[int], scores: torch.Tensor) -> int:
        """The token row ``row`` emits after ``generated``, given the model's ``scores`` (vocabulary,)."""
        eos = self.tokenizer.eos_token_id
        if row in self.forced:
            return self.forced[row].pop(0) if self.forced[row] else eos
        if eos in generated:  # a finished row of a batch: generate pads it
            return eos
        allowed = self.enforcer.get_allowed_tokens(generated).allowed_tokens
        candidates = torch.from_numpy(np.asarray(allowed, dtype=np.int64)).to(scores.device)  # far faster than a list
        best = int(candidates[scores[candidates].argmax()])
        if best == eos:
            return best
        left = self.max_new_tokens - len(generated) - 1
        if left >= self.longest_completion or self._cost(self.tokenizer.decode([*generated, best])) <= left:
            return best
        self.forced[row] = self._completion(self.tokenizer.decode(generated))
        return self.forced[row].pop(0)

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        if self.start is None:
            self.start = input_ids.shape[1]
        constrained = torch.full_like(scores, float("-inf"))
        for row in range(len(input_ids)):
            token = self.next_token(row, input_ids[row, self.start :].tolist(), scores[row])
            constrained[row, token] = 0.0
        return constrained
