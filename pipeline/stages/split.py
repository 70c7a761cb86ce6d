"""Split stage (SPEC §3.14): assignments.parquet and the decisions with their split; fails on leakage.

The assignment rule is ``pipeline.core.split``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.config import SplitParams
from pipeline.core.split import SplitError, assign_splits, check_leakage
from schemas.atomic import atomic_path
from schemas.records import Decision, Record, RecordingMetadata
from schemas.split import SplitAssignment, SplitDecision
from schemas.tables import read_records, write_table, write_table_by_group
from schemas.vocab import Organ, Split

R = TypeVar("R", bound=Record)


@dataclass(frozen=True)
class SplitSummary:
    """Recordings and decisions per split, as the CLI prints them."""

    recordings: Mapping[Split, int]
    decisions: Mapping[Split, int]
    out_dir: Path

    def __str__(self) -> str:
        parts = (f"{s} {self.recordings[s]} recordings / {self.decisions[s]} decisions" for s in Split)
        return f"split: {', '.join(parts)} -> {self.out_dir}"


def split(recordings_table: Path, decisions_table: Path, out_dir: Path, split: SplitParams) -> SplitSummary:
    """Write ``assignments.parquet`` and ``decisions.parquet`` (every decision with its split)
    to ``out_dir``, replaced atomically, and fail on leakage in what was written.

    Decisions are read, written and read back one episode at a time, so memory holds one
    episode's decisions, not the table.
    """
    recordings = read_records(recordings_table, RecordingMetadata)
    organs = {m.recording_id: m.organ for m in recordings}
    splits = assign_splits(organs, split.seed, split.fractions)
    return write_split(splits, organs, decisions_table, out_dir, source=str(recordings_table))


def write_split(
    splits: Mapping[str, Split], organs: Mapping[str, Organ], decisions_table: Path, out_dir: Path, source: str
) -> SplitSummary:
    """The split stage's outputs for a given assignment of recordings to splits (``split``'s, or
    one split for all, as the zero-shot stage's re-simulated test recordings); ``source`` names
    where the assigned recordings come from, for the error on decisions of others."""
    keys = pq.read_table(decisions_table, columns=["episode_id", "recording_id"])
    unknown = sorted(set(pc.unique(keys["recording_id"]).to_pylist()) - set(splits))
    if unknown:
        raise SplitError(f"{decisions_table}: decisions of recordings not in {source}: {', '.join(unknown)}")
    episodes = sorted(pc.unique(keys["episode_id"]).to_pylist())
    decisions: Counter[Split] = Counter()

    def with_split() -> Iterator[list[SplitDecision]]:
        for rows in _by_episode(decisions_table, Decision, episodes):
            split_rows = [SplitDecision(**row.model_dump(), split=splits[row.recording_id]) for row in rows]
            decisions.update(row.split for row in split_rows)
            yield split_rows

    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        assignments = [SplitAssignment(recording_id=r, organ=organs[r], split=s) for r, s in splits.items()]
        write_table(assignments, SplitAssignment, tmp / "assignments.parquet")
        write_table_by_group(with_split(), SplitDecision, tmp / "decisions.parquet")
        written = _by_episode(tmp / "decisions.parquet", SplitDecision, episodes)
        check_leakage(row for rows in written for row in rows)
    return SplitSummary(Counter(splits.values()), decisions, out_dir)


def _by_episode(path: Path, model: type[R], episodes: Iterable[str]) -> Iterator[list[R]]:
    for episode in episodes:
        yield read_records(path, model, {"episode_id": episode})
