"""Labels stage (SPEC §3.5-3.13): the decisions and episodes tables of every recording.

The rules per episode live in ``pipeline.core.labelling``; this stage reads each
recording's rows, labels the episodes in parallel and writes them in recording order.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import ExecutorParams, LabelParams
from pipeline.core.executor import map_episodes
from pipeline.core.labelling import episode_id, label_episode, read_episode_inputs
from schemas.records import Decision, Episode, RecordingMetadata
from schemas.tables import read_records, write_table, write_table_by_group


@dataclass(frozen=True)
class _Job:
    metadata: RecordingMetadata
    hulls: Path
    review_dir: Path
    ingest_dir: Path
    params: LabelParams


def _label_job(job: _Job) -> tuple[list[Decision], Episode]:
    return label_episode(read_episode_inputs(job.metadata, job.hulls, job.review_dir, job.ingest_dir), job.params)


def _decisions(batches: Iterator[tuple[list[Decision], Episode]], episodes: list[Episode]) -> Iterator[list[Decision]]:
    for decisions, episode in batches:
        episodes.append(episode)
        yield decisions


def label(
    hulls: Path, review_dir: Path, ingest_dir: Path, out_dir: Path, labels: LabelParams, executor: ExecutorParams
) -> tuple[int, int]:
    """Decisions and episodes tables for every reviewed recording (the review import's
    ``recordings.parquet``: not those it left out); returns (episodes, decisions).

    Episodes are labelled in parallel and written one at a time, in recording order, so
    memory holds a few episodes, not the dataset.
    """
    recordings = sorted(  # in episode order: the decisions table is written episode by episode
        read_records(review_dir / "recordings.parquet", RecordingMetadata), key=lambda m: episode_id(m.recording_id)
    )

    jobs = [_Job(m, hulls, review_dir, ingest_dir, labels) for m in recordings]
    episodes: list[Episode] = []
    out_dir.mkdir(parents=True, exist_ok=True)
    batches = _decisions(map_episodes(_label_job, jobs, executor, desc="labels"), episodes)
    write_table_by_group(batches, Decision, out_dir / "decisions.parquet")
    write_table(episodes, Episode, out_dir / "episodes.parquet")
    return len(episodes), sum(e.n_steps for e in episodes)
