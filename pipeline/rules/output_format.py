"""The policy's output Y_k (SPEC §4, Output format): six tagged fields, in order.

``format_output`` writes the training target and the expert policy's answer; ``parse_output``
reads any generated string back and never raises: a missing, repeated, out-of-order or
out-of-vocabulary field is reported in ``problems`` and left ``None``, so the evaluation
counts it as wrong and the runtime can fall back safely. ``output_pattern`` and
``shortest_completion`` give the same format as a grammar, for constrained decoding
(training/constrained.py).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import StrEnum

from schemas.vocab import MotionAction, NavigationState, OpeningShape, ReconstructionAction, SafetyConstraint

FIELDS: tuple[str, ...] = (
    "reasoning",
    "navigation_state",
    "safety_constraint",
    "opening_shape",
    "motion_action",
    "reconstruction_action",
)
_VOCAB: dict[str, type[StrEnum]] = {
    "navigation_state": NavigationState,
    "safety_constraint": SafetyConstraint,
    "opening_shape": OpeningShape,
    "motion_action": MotionAction,
    "reconstruction_action": ReconstructionAction,
}
REASONING_CHARS = "[ -;=-~]"  # printable ASCII but '<' (which would open a tag): all that reasoning_text writes
_TAG = re.compile(r"<(?P<name>[a-z_]+)>(?P<value>.*?)</(?P=name)>", re.DOTALL)


@dataclass(frozen=True)
class DecisionOutput:
    """The six fields of one decision."""

    reasoning: str
    navigation_state: NavigationState
    safety_constraint: SafetyConstraint
    opening_shape: OpeningShape
    motion_action: MotionAction
    reconstruction_action: ReconstructionAction


def format_output(output: DecisionOutput) -> str:
    """``<reasoning>...</reasoning>\\n<navigation_state>...</navigation_state>...`` in FIELDS order."""
    return "\n".join(f"<{name}>{getattr(output, name)}</{name}>" for name in FIELDS)


@dataclass(frozen=True)
class ParsedOutput:
    """What could be read from a generated string; a field is ``None`` when it could not."""

    text: str
    reasoning: str | None = None
    navigation_state: NavigationState | None = None
    safety_constraint: SafetyConstraint | None = None
    opening_shape: OpeningShape | None = None
    motion_action: MotionAction | None = None
    reconstruction_action: ReconstructionAction | None = None
    problems: tuple[str, ...] = field(default=())

    @property
    def valid(self) -> bool:
        """All six fields present, once each, in order, and in their vocabularies."""
        return not self.problems


def parse_output(text: str) -> ParsedOutput:
    """Parse the six tags of ``text``; never raises (malformed output yields ``problems``)."""
    found: dict[str, str] = {}
    order: list[str] = []
    problems: list[str] = []
    for match in _TAG.finditer(text):
        name, value = match["name"], match["value"].strip()
        if name not in FIELDS:
            problems.append(f"unknown tag <{name}>")
            continue
        if name in found:
            problems.append(f"repeated tag <{name}>")
            continue
        found[name] = value
        order.append(name)
    values: dict[str, object] = {}
    for name in FIELDS:
        if name not in found:
            problems.append(f"missing tag <{name}>")
        elif name == "reasoning":
            values[name] = found[name]
        else:
            try:
                values[name] = _VOCAB[name](found[name])
            except ValueError:
                problems.append(f"<{name}> value {found[name]!r} is not one of {[v.value for v in _VOCAB[name]]}")
    if order != [name for name in FIELDS if name in found]:
        problems.append(f"tags out of order: {order}")
    return ParsedOutput(text=text, problems=tuple(problems), **values)  # type: ignore[arg-type]


def output_pieces() -> list[str | tuple[str, ...] | None]:
    """The format as a sequence: fixed text (str), the free reasoning (None), and each closed
    vocabulary (a tuple of its values), in the order ``format_output`` writes them."""
    pieces: list[str | tuple[str, ...] | None] = []
    for i, name in enumerate(FIELDS):
        pieces.append(("\n" if i else "") + f"<{name}>")
        pieces.append(None if name == "reasoning" else tuple(v.value for v in _VOCAB[name]))
        pieces.append(f"</{name}>")
    return pieces


def output_pattern() -> str:
    """A regular expression whose language is exactly the well-formed outputs."""
    parts = []
    for piece in output_pieces():
        if piece is None:
            parts.append(f"{REASONING_CHARS}*")
        elif isinstance(piece, tuple):
            parts.append("(" + "|".join(re.escape(v) for v in piece) + ")")
        else:
            parts.append(re.escape(piece).replace("\\\n", r"\n"))
    return "".join(parts)


def shortest_completion(prefix: str) -> str | None:
    """The shortest text that makes ``prefix`` a well-formed output (each open choice closed by
    its shortest value consistent with the prefix, the reasoning closed where it stands), or
    ``None`` when ``prefix`` starts no well-formed output."""
    completion, rest = [], prefix
    for piece in output_pieces():
        if piece is None:
            end = rest.find("<")
            free, rest = (rest, "") if end < 0 else (rest[:end], rest[end:])
            if re.fullmatch(f"{REASONING_CHARS}*", free) is None:
                return None
        elif isinstance(piece, tuple):
            if rest:
                whole = [v for v in piece if rest.startswith(v)]
                started = [v for v in piece if v.startswith(rest)]
                if whole and not (started and len(rest) < max(map(len, started))):
                    rest = rest[len(max(whole, key=len)) :]
                    continue
                if not started:
                    return None
                completion.append(min(started, key=len)[len(rest) :])
                rest = ""
            else:
                completion.append(min(piece, key=len))
        elif rest:
            if piece.startswith(rest):
                completion.append(piece[len(rest) :])
                rest = ""
            elif rest.startswith(piece):
                rest = rest[len(piece) :]
            else:
                return None
        else:
            completion.append(piece)
    return None if rest else "".join(completion)


def prefix_states() -> list[str]:
    """One prefix for every place a prefix of a well-formed output can stop: each character of
    the fixed text, each prefix of each vocabulary value, the reasoning (whose content never
    changes what completes it). Their ``shortest_completion``s are all the completions there are."""
    states, before = [], ""
    for piece in output_pieces():
        if piece is None:
            states.append(before)
        elif isinstance(piece, tuple):
            states.extend(before + value[:j] for value in piece for j in range(len(value) + 1))
            before += piece[0]
            continue
        else:
            states.extend(before + piece[:j] for j in range(len(piece)))
            before += piece
    return states


def normalised(text: str) -> str:
    """The Semantic score's comparison form: all whitespace removed."""
    return "".join(text.split())
