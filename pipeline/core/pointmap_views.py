"""Which frames of an episode get point maps (SPEC §3.16): the views its decisions use.

An original episode's views are every frame in some decision's ``geometry_frames`` (the
geometry rule, :mod:`pipeline.rules.geometry`, over the labels' executed states), in order;
an episode that never has geometry has none. Used by the pointmaps stage and the audit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from schemas.records import Decision
from schemas.tables import read_table
from schemas.vocab import ORIGINAL

COLUMNS = ("episode_id", "recording_id", "geometry_frames")


@dataclass(frozen=True)
class EpisodeViews:
    """The frames of one episode that get point maps."""

    episode_id: str
    recording_id: str
    frames: tuple[int, ...]


def active_views(decisions: Path) -> list[EpisodeViews]:
    """Every original episode with the frames its decisions' geometry uses, sorted by episode."""
    return table_views(read_table(decisions, Decision, where={"variant": ORIGINAL}))


def table_views(table: pa.Table) -> list[EpisodeViews]:
    """``active_views`` of a table of original decisions (at least the ``COLUMNS``), e.g. the
    assembled dataset's, which the audit checks against."""
    recording: dict[str, str] = {}
    frames: dict[str, set[int]] = {}
    for episode, rec, used in zip(*(table.column(c).to_pylist() for c in COLUMNS)):
        recording[episode] = rec
        frames.setdefault(episode, set()).update(used)
    return [EpisodeViews(e, recording[e], tuple(sorted(frames[e]))) for e in sorted(recording)]
