"""Which frames of an episode get point maps (SPEC §3.16): the reconstruction-active span.

The views are the frames from the episode's first decision with reconstruction ON to its
last one, inclusive, every ``pointmaps.frame_stride``-th; an episode with no ON decision has
none. Used by the pointmaps stage and the audit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from schemas.records import Decision
from schemas.tables import read_table
from schemas.vocab import ORIGINAL, ReconstructionState


@dataclass(frozen=True)
class EpisodeViews:
    """The frames of one episode that get point maps."""

    episode_id: str
    recording_id: str
    frames: tuple[int, ...]


def active_views(decisions: Path, stride: int) -> list[EpisodeViews]:
    """Every original episode with its reconstruction-active frames, sorted by episode."""
    return table_views(read_table(decisions, Decision, where={"variant": ORIGINAL}), stride)


def table_views(table: pa.Table, stride: int) -> list[EpisodeViews]:
    """``active_views`` of a table of original decisions (episode_id, recording_id, frame_index and
    reconstruction_state columns), e.g. the assembled dataset's, which the audit checks against."""
    episodes = dict(zip(table.column("episode_id").to_pylist(), table.column("recording_id").to_pylist()))
    on = table.filter(pc.equal(table.column("reconstruction_state"), ReconstructionState.ON.value))
    spans = on.group_by("episode_id").aggregate([("frame_index", "min"), ("frame_index", "max")])
    first = dict(zip(spans.column("episode_id").to_pylist(), spans.column("frame_index_min").to_pylist()))
    last = dict(zip(spans.column("episode_id").to_pylist(), spans.column("frame_index_max").to_pylist()))
    return [
        EpisodeViews(e, episodes[e], tuple(range(first[e], last[e] + 1, stride)) if e in first else ())
        for e in sorted(episodes)
    ]
