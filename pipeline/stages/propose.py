"""Propose stage (SPEC §3.2): machine mask proposals for every recording.

The backend (``propose.backend``) is SAM 3 from a local checkpoint or the embedded
classical proposer (``pipeline.proposers``); one worker process per recording at a time.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import ExecutorParams, ProposeParams
from pipeline.core.executor import map_episodes
from pipeline.core.raw_layout import VIDEO
from pipeline.proposers.base import Proposer
from pipeline.proposers.proposals import make_proposer, recording_proposals
from schemas.records import Proposal, RecordingMetadata
from schemas.tables import read_records, write_table


@dataclass(frozen=True)
class _Job:
    metadata: RecordingMetadata
    video: Path
    params: ProposeParams


@functools.lru_cache(maxsize=1)
def _worker_proposer(params_json: str) -> Proposer:
    """One proposer per worker process: a model is loaded and hashed once, not per recording."""
    return make_proposer(ProposeParams.model_validate_json(params_json))


def _propose_job(job: _Job) -> list[Proposal]:
    proposer = _worker_proposer(job.params.model_dump_json())
    return list(recording_proposals(proposer, job.metadata, job.video, job.params))


def propose(recordings_table: Path, raw_root: Path, out: Path, propose: ProposeParams, executor: ExecutorParams) -> int:
    """Proposals for every ingested recording, one worker process per recording at a time."""
    recordings = read_records(recordings_table, RecordingMetadata)
    jobs = [_Job(m, raw_root / m.recording_id / VIDEO, propose) for m in recordings]
    proposals = [p for batch in map_episodes(_propose_job, jobs, executor, desc="propose") for p in batch]
    write_table(proposals, Proposal, out)
    return len(proposals)
