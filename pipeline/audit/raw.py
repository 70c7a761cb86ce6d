"""Audit of the raw recordings: every file against the manifest (size, sha256), the recordings
and command-log tables against the raw metadata.json and commands.csv they came from, and every
recording directory of the raw root in the dataset or left out of it with its reason."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from pipeline.audit.core import CheckResult, compare_records, show
from pipeline.config import ExecutorParams
from pipeline.core.dataset_layout import DatasetDir
from pipeline.core.executor import map_episodes
from pipeline.core.labelling import episode_id
from pipeline.core.raw_checks import IngestError, discover_recordings, load_commands, load_metadata
from pipeline.core.raw_layout import COMMANDS, METADATA, RAW_FILES
from schemas.atomic import sha256_file
from schemas.audit import AuditCheck, Violation
from schemas.records import ExcludedRecording, FrameRecord, ManifestEntry, RecordingMetadata
from schemas.tables import read_records


@dataclass(frozen=True)
class _RecordingJob:
    recording_id: str
    metadata: RecordingMetadata | None  # the recordings table's row
    entries: tuple[ManifestEntry, ...]
    raw: Path
    frames_table: Path


def _violation(
    job: _RecordingJob, table: str, field: str, expected: str, found: str, row: str | None = None
) -> Violation:
    return Violation(
        check=AuditCheck.RAW,
        table=table,
        episode=episode_id(job.recording_id),
        row=row,
        field=field,
        expected=expected,
        found=found,
    )


def _file_violations(job: _RecordingJob) -> list[Violation]:
    out = []
    listed = {e.path for e in job.entries}
    for name in RAW_FILES:
        if f"{job.recording_id}/{name}" not in listed:
            out.append(_violation(job, "manifest", "path", f"{job.recording_id}/{name} listed", "not listed"))
    for entry in job.entries:
        path = job.raw / entry.path
        if not path.is_file():
            out.append(_violation(job, "manifest", "file", f"{path} (sha256 {entry.sha256})", "missing", entry.path))
            continue
        size, digest = path.stat().st_size, sha256_file(path)
        if size != entry.size_bytes:
            out.append(_violation(job, "manifest", "size_bytes", str(entry.size_bytes), str(size), str(path)))
        if digest != entry.sha256:
            out.append(_violation(job, "manifest", "sha256", entry.sha256, digest, str(path)))
    return out


def _source_violations(job: _RecordingJob) -> list[Violation]:
    """The recordings row and the command log as ingest reads them from the raw files now."""
    directory = job.raw / job.recording_id
    metadata, problems = load_metadata(directory / METADATA, job.recording_id)
    out = [
        _violation(job, "recordings", "metadata", f"a valid {METADATA}", p, str(directory / METADATA)) for p in problems
    ]
    if metadata is not None and job.metadata is not None and metadata != job.metadata:
        stored, raw = job.metadata.model_dump(), metadata.model_dump()
        out += [
            _violation(job, "recordings", name, show(raw[name]), show(stored[name]), str(directory / METADATA))
            for name in stored
            if stored[name] != raw[name]
        ]
    frame_count = job.metadata.frame_count if job.metadata is not None else None
    commands, problems = load_commands(directory / COMMANDS, job.recording_id, frame_count)
    out += [
        _violation(job, "frames", "commands", f"a valid {COMMANDS}", p, str(directory / COMMANDS)) for p in problems
    ]
    if not problems:
        stored_commands = read_records(job.frames_table, FrameRecord, {"recording_id": job.recording_id})
        out += compare_records(
            AuditCheck.RAW,
            "frames",
            episode_id(job.recording_id),
            commands,
            stored_commands,
            key=lambda c: c.frame_index,
            where=lambda c: (None, f"frame {c.frame_index}"),
            fields=tuple(FrameRecord.model_fields),
        )
    return out


def _recording_job(job: _RecordingJob) -> list[Violation]:
    if job.metadata is None:
        return [_violation(job, "recordings", "row", "a recording listed in the manifest", "missing")]
    return _file_violations(job) + _source_violations(job)


def _coverage_violations(ds: DatasetDir, recordings: set[str]) -> list[Violation]:
    """A raw recording neither in the dataset nor left out with its reason, or one both in it and left out."""
    excluded = {e.recording_id for e in read_records(ds.layout.table("excluded_recordings"), ExcludedRecording)}
    try:
        raw = {directory.name for directory in discover_recordings(ds.raw)}
    except IngestError as exc:
        return [
            Violation(
                check=AuditCheck.RAW,
                table="recordings",
                field="raw root",
                expected="a directory of recording directories",
                found=str(exc),
            )
        ]
    missing = [
        Violation(
            check=AuditCheck.RAW,
            table="recordings",
            episode=episode_id(r),
            row=str(ds.raw / r),
            field="row",
            expected="the raw recording, or its row in excluded_recordings with the reason",
            found="missing",
        )
        for r in sorted(raw - recordings - excluded)
    ]
    return missing + [
        Violation(
            check=AuditCheck.RAW,
            table="excluded_recordings",
            episode=episode_id(r),
            field="recording_id",
            expected="a recording left out of the dataset",
            found="in the recordings table too",
        )
        for r in sorted(excluded & recordings)
    ]


def raw_check(ds: DatasetDir, executor: ExecutorParams) -> CheckResult:
    """Every recording's raw files (hashed in parallel, one recording per worker), and every raw
    recording accounted for."""
    entries: dict[str, list[ManifestEntry]] = defaultdict(list)
    for entry in read_records(ds.layout.table("manifest"), ManifestEntry):
        entries[entry.recording_id].append(entry)
    recordings = {m.recording_id: m for m in read_records(ds.layout.table("recordings"), RecordingMetadata)}
    jobs = [
        _RecordingJob(r, recordings.get(r), tuple(entries.get(r, ())), ds.raw, ds.layout.table("frames"))
        for r in sorted(set(entries) | set(recordings))
    ]
    result = CheckResult(_coverage_violations(ds, set(recordings)))
    for found in map_episodes(_recording_job, jobs, executor, "audit raw"):
        result.violations += found
    result.checked["raw files"] = sum(len(v) for v in entries.values())
    result.checked["recordings with raw files"] = len(recordings)
    return result
