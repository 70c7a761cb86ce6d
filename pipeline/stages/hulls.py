"""Hulls stage (SPEC §3.4): the convex hull of every reviewed instance, a recording at a time, in parallel.

The geometry is ``pipeline.core.hulls``; this stage reads the instances table and writes the hulls table.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.config import ExecutorParams
from pipeline.core.executor import map_episodes
from pipeline.core.hulls import RecordingHulls, recording_hulls
from schemas.records import Hull
from schemas.tables import write_table_by_group


@dataclass
class HullsSummary:
    """What the stage wrote and what it dropped."""

    recordings: int = 0
    per_class: Counter[str] = field(default_factory=Counter)
    deleted: int = 0
    degenerate: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        classes = ", ".join(f"{name} {n}" for name, n in sorted(self.per_class.items()))
        dropped = f": {', '.join(self.degenerate)}" if self.degenerate else ""
        return (
            f"hulls: {self.recordings} recordings, {self.per_class.total()} hulls ({classes}), "
            f"{self.deleted} deleted instance(s) skipped, {len(self.degenerate)} degenerate dropped{dropped}"
        )


def hulls(instances_table: Path, out: Path, executor: ExecutorParams) -> HullsSummary:
    """Write the convex hull of every reviewed instance in ``instances_table`` to ``out``."""
    ids = pq.read_table(instances_table, columns=["recording_id"]).column("recording_id")
    recordings = sorted(pc.unique(ids).to_pylist())
    summary = HullsSummary(recordings=len(recordings))
    results = map_episodes(functools.partial(recording_hulls, instances_table), recordings, executor, "hulls")
    write_table_by_group(_collect(results, summary), Hull, out)
    return summary


def _collect(results: Iterable[RecordingHulls], summary: HullsSummary) -> Iterator[list[Hull]]:
    """Each recording's hulls in turn (one recording in memory), tallied into ``summary``."""
    for result in results:
        summary.per_class.update(h.instance_class.value for h in result.hulls)
        summary.deleted += result.deleted
        summary.degenerate += result.degenerate
        yield result.hulls
