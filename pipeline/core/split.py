"""Split assignment (SPEC §3.14): every recording, and everything derived from it, in one split.

Splits are assigned by original recording, stratified by organ and deterministic from the
seed: each organ's recording ids, sorted, are permuted by
``numpy.random.default_rng([seed, *organ.encode()])`` and the permutation is cut into
train, val and test, in that order, with the counts of :func:`split_counts`. Augmented
variants keep their recording's id, so they inherit its split.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping
from fractions import Fraction

import numpy as np

from schemas.errors import EndoCausalError
from schemas.split import SplitDecision
from schemas.vocab import Organ, Split


class SplitError(EndoCausalError, ValueError):
    """The split cannot be made: bad fractions, or decisions of an unknown recording."""


class SplitLeakageError(SplitError):
    """A recording has rows in more than one split; the message names each one."""


def split_counts(sizes: Mapping[Organ, int], fractions: Mapping[Split, float]) -> dict[Organ, dict[Split, int]]:
    """How many recordings of each organ go to each split.

    1. Largest remainder per organ: each split gets floor(n_organ x fraction); the organ's
       remaining recordings go one at a time to its splits with the largest remainders
       (at most one each); equal remainders go to the split furthest below its overall
       quota N x fraction given the counts so far, then in train, val, test order.
       Organs are taken in vocabulary order.
    2. An organ with recordings but none in train moves one to train from its larger other
       split (test on a tie).
    3. With N >= 3 recordings, a split with a positive fraction that is still empty takes
       one train recording from the organ with the most train recordings, if it has at
       least two (the first organ on a tie). So every organ is in train, and val and test
       are non-empty whenever N >= (organs present) + 2.
    """
    share = _shares(fractions)
    organs = sorted(sizes, key=list(Organ).index)
    total = sum(sizes.values())
    counts = {o: {s: math.floor(sizes[o] * share[s]) for s in Split} for o in organs}
    overall = {s: sum(counts[o][s] for o in organs) for s in Split}
    for organ in organs:
        remainder = {s: sizes[organ] * share[s] - counts[organ][s] for s in Split}
        free = list(Split)
        for _ in range(sizes[organ] - sum(counts[organ].values())):
            best = max(free, key=lambda s: (remainder[s], total * share[s] - overall[s], -list(Split).index(s)))
            free.remove(best)
            counts[organ][best] += 1
            overall[best] += 1
    for organ in organs:
        if sizes[organ] and not counts[organ][Split.TRAIN]:
            donor = max((Split.VAL, Split.TEST), key=lambda s: (counts[organ][s], s is Split.TEST))
            counts[organ][donor] -= 1
            counts[organ][Split.TRAIN] += 1
    if total >= 3:
        for target in (Split.VAL, Split.TEST):
            donors = [o for o in organs if counts[o][Split.TRAIN] >= 2]
            if share[target] and donors and not any(counts[o][target] for o in organs):
                donor = max(donors, key=lambda o: counts[o][Split.TRAIN])
                counts[donor][Split.TRAIN] -= 1
                counts[donor][target] += 1
    return counts


def assign_splits(recordings: Mapping[str, Organ], seed: int, fractions: Mapping[Split, float]) -> dict[str, Split]:
    """The split of every recording (id -> organ), stratified by organ, sorted by id."""
    by_organ: dict[Organ, list[str]] = defaultdict(list)
    for recording_id in sorted(recordings):
        by_organ[recordings[recording_id]].append(recording_id)
    counts = split_counts({organ: len(ids) for organ, ids in by_organ.items()}, fractions)
    splits: dict[str, Split] = {}
    for organ, ids in by_organ.items():
        order = np.random.default_rng([seed, *organ.value.encode()]).permutation(len(ids))
        labels = [s for s in Split for _ in range(counts[organ][s])]
        splits.update((ids[i], label) for i, label in zip(order, labels))
    return dict(sorted(splits.items()))


def check_leakage(rows: Iterable[SplitDecision]) -> None:
    """Raise ``SplitLeakageError`` naming every recording found in more than one split,
    with its episodes (and their variants) in each."""
    placed: dict[str, dict[Split, set[tuple[str, str]]]] = defaultdict(lambda: defaultdict(set))
    for row in rows:
        placed[row.recording_id][row.split].add((row.episode_id, row.variant))
    leaks = [
        f"recording {recording_id}: "
        + "; ".join(
            f"{s}: " + ", ".join(f"{episode} ({variant})" for episode, variant in sorted(by_split[s]))
            for s in Split
            if s in by_split
        )
        for recording_id, by_split in sorted(placed.items())
        if len(by_split) > 1
    ]
    if leaks:
        raise SplitLeakageError(f"{len(leaks)} recording(s) in more than one split:\n" + "\n".join(leaks))


def _shares(fractions: Mapping[Split, float]) -> dict[Split, Fraction]:
    """The fractions as exact rationals (0.1 is 1/10) summing to exactly 1, after checking them."""
    if set(fractions) != set(Split):
        raise SplitError(f"fractions must name exactly {', '.join(Split)}, got {', '.join(map(str, fractions))}")
    if fractions[Split.TRAIN] <= 0 or min(fractions.values()) < 0 or abs(sum(fractions.values()) - 1) > 1e-9:
        raise SplitError(f"fractions must be >= 0 (train > 0) and sum to 1, got {dict(fractions)}")
    exact = {s: Fraction(fractions[s]).limit_denominator(1_000_000) for s in Split}
    return {s: share / sum(exact.values()) for s, share in exact.items()}
