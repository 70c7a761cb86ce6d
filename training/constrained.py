"""Constrained greedy decoding of the six-field output (``train.decode.constrained``).

lm-format-enforcer walks the tokenizer's prefix tree with the format's regular expression
(:func:`pipeline.rules.output_format.output_pattern`): only tokens that keep the text a
prefix of a well-formed output may follow, the end-of-turn token only once it is whole.
That alone allows every spelling of the fixed tags, so a model can spend the token budget
(``max_new_tokens``, 192 in the spec) before the last tag closes. The budget guard here
makes validity hold by construction: before each greedy token it checks that the
tokenizer's own encoding of the shortest completion after it still fits the tokens left,
and otherwise emits that completion of the text so far (which fitted at the previous step).

lm-format-enforcer's transformers integration imports a module transformers 5 no longer
has, so the tokenizer data are built here from its documented parts.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import torch
from lmformatenforcer import RegexParser, TokenEnforcer
from lmformatenforcer.tokenenforcer import TokenEnforcerTokenizerData
from transformers import LogitsProcessor, PreTrainedTokenizerBase

from pipeline.rules.output_format import output_pattern, shortest_completion
from training.errors import TrainingError


@cache
def format_parser() -> RegexParser:
    """The format's character-level parser; compiling the regex takes a second or two, so once."""
    return RegexParser(output_pattern())


def tokenizer_data(tokenizer: PreTrainedTokenizerBase) -> TokenEnforcerTokenizerData:
    """lm-format-enforcer's view of ``tokenizer``: every regular token's text (built once per tokenizer)."""
    special = set(tokenizer.all_special_ids)
    regular = [(i, tokenizer.decode([i]), False) for i in range(len(tokenizer)) if i not in special]
    return TokenEnforcerTokenizerData(regular, tokenizer.decode, tokenizer.eos_token_id, False, len(tokenizer))


class SixFieldConstraint(LogitsProcessor):
    """Greedy over the allowed tokens, within ``max_new_tokens`` (the end-of-turn token included).

    One instance per ``generate`` call; each row of the batch keeps its own forced tail.
    """

    def __init__(self, tokenizer: PreTrainedTokenizerBase, data: TokenEnforcerTokenizerData, max_new_tokens: int):
        self.tokenizer, self.max_new_tokens = tokenizer, max_new_tokens
        self.enforcer = TokenEnforcer(data, format_parser())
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
            self.costs[completion] = len(self.tokenizer(completion, add_special_tokens=False)["input_ids"]) + 1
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
        if self._cost(self.tokenizer.decode([*generated, best])) <= left:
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
