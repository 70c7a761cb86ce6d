"""Ingest stage (SPEC §3.1): validate raw recordings, checksum them, write the ingest tables.

Every recording is checked in parallel (``pipeline.core.raw_checks``); if any is broken,
all problems are raised together and nothing is written. Otherwise ``manifest.parquet``,
``recordings.parquet`` and ``frames.parquet`` replace the output directory in one rename.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import ExecutorParams, IngestParams
from pipeline.core.executor import map_episodes
from pipeline.core.raw_checks import IngestError, check_recording, discover_recordings
from schemas.atomic import atomic_path
from schemas.records import FrameRecord, ManifestEntry, RecordingMetadata
from schemas.tables import write_table


@dataclass(frozen=True)
class IngestSummary:
    recordings: int
    frames: int
    bytes_hashed: int
    out_dir: Path

    def __str__(self) -> str:
        return (
            f"ingested {self.recordings} recordings, {self.frames} frames, "
            f"{self.bytes_hashed} bytes hashed -> {self.out_dir}"
        )


def ingest(raw_root: str | Path, out_dir: str | Path, ingest: IngestParams, executor: ExecutorParams) -> IngestSummary:
    """Validate every recording under ``raw_root``; write the three tables to ``out_dir`` atomically."""
    raw_root, out_dir = Path(raw_root), Path(out_dir)
    directories = discover_recordings(raw_root)
    check = functools.partial(check_recording, expected_fps=ingest.fps)
    checks = list(map_episodes(check, directories, executor, desc="ingest"))
    problems = [problem for result in checks for problem in result.problems]
    if problems:
        broken = sum(bool(result.problems) for result in checks)
        raise IngestError(f"{broken} of {len(checks)} recordings are invalid:\n" + "\n".join(problems))
    manifest = [entry for result in checks for entry in result.manifest]
    frames = [frame for result in checks for frame in result.frames]
    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        write_table(manifest, ManifestEntry, tmp / "manifest.parquet")
        write_table([result.metadata for result in checks], RecordingMetadata, tmp / "recordings.parquet")
        write_table(frames, FrameRecord, tmp / "frames.parquet")
    return IngestSummary(len(checks), len(frames), sum(entry.size_bytes for entry in manifest), out_dir)
