"""Review-import stage (SPEC §3.3): the annotators' reviewed files back into the pipeline.

Each recording's reviewed file (``review.dir``, format ``review.format``) is imported,
every instance matched to the proposals (accepted / edited / added / deleted, with IoU,
reviewer, review time and needs-review flag) and every event kept. Strict mode fails
listing every bad element (file, frame, element, reason); lenient mode quarantines them
into ``report.md`` and keeps every valid element.

A file that cannot be read at all (not XML or JSON, truncated, not UTF-8, another format or
version, an entity bomb) or is missing fails strict mode naming the file; lenient mode
quarantines it with its reason and imports the other files. A recording of which lenient mode
read no review is left out of the dataset: ``excluded.parquet`` holds each with its reason,
``recordings.parquet`` the ingested recordings that stay, the ones the later stages label,
split and assemble.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from annotator.coco import read_coco
from annotator.cvat_import import read_cvat
from annotator.labelstudio import read_labelstudio_export
from annotator.matching import review_annotations
from annotator.review import ImportFailed, ImportProblem, ImportResult, ReviewedEvent
from pipeline.config import ReviewParams
from schemas.atomic import atomic_path
from schemas.records import Event, ExcludedRecording, InstanceAnnotation, Proposal, RecordingMetadata
from schemas.tables import read_records, write_table

SUFFIX = {"cvat": ".xml", "coco": ".json"}  # one reviewed file per recording


@dataclass(frozen=True)
class ReviewSummary:
    recordings: int
    instances: int
    events: int
    statuses: dict[str, int]
    problems: int
    excluded: list[str]

    def __str__(self) -> str:
        status = ", ".join(f"{k} {v}" for k, v in sorted(self.statuses.items()))
        left_out = f" ({len(self.excluded)} left out: {', '.join(self.excluded)})" if self.excluded else ""
        return (
            f"review import: {self.recordings} recordings{left_out}, {self.instances} instances ({status}), "
            f"{self.events} events, {self.problems} problem(s) reported"
        )


@dataclass(frozen=True)
class UnreadFile:
    """A reviewed file lenient mode could not read at all; the import went on without it."""

    file: str
    recording_id: str | None  # the recording it was for, when the format has one file per recording
    problems: list[ImportProblem]

    @property
    def reason(self) -> str:
        return "; ".join(f"{p.element}: {p.reason}" for p in self.problems)


@dataclass
class ReviewImport:
    """Every file's import merged, the files lenient mode could not read and the recordings it left out."""

    result: ImportResult = field(default_factory=lambda: ImportResult(reviewed_frames=set()))
    unread: list[UnreadFile] = field(default_factory=list)
    excluded: list[ExcludedRecording] = field(default_factory=list)


def import_reviews(review_dir: Path, recordings: list[RecordingMetadata], params: ReviewParams) -> ReviewImport:
    """Every reviewed file, imported and merged (strict unless ``params.lenient``).

    CVAT and COCO: one file per recording, ``<recording_id>.xml`` / ``.json``; a recording
    without one is an error. Label Studio: every ``*.json`` export in the folder. In lenient
    mode a file that cannot be read is set aside (``unread``) and every recording with no
    reviewed frame is ``excluded`` with the reason; an import that keeps no recording fails.
    """
    by_id = {m.recording_id: m for m in recordings}
    if params.format == "labelstudio":
        files = sorted(review_dir.glob("*.json"))
        if not files:
            raise ImportFailed([ImportProblem(str(review_dir), "folder", "no Label Studio export (*.json) found")])
        reads = [(path, None, partial(read_labelstudio_export, path, by_id, lenient=params.lenient)) for path in files]
    else:
        paths = [review_dir / f"{m.recording_id}{SUFFIX[params.format]}" for m in recordings]
        reads = [(path, m.recording_id, partial(_read_one, path, m, params)) for path, m in zip(paths, recordings)]
    merged, failures = ReviewImport(), []
    for path, recording_id, reader in reads:
        try:
            _merge(merged.result, reader())
        except ImportFailed as exc:  # lenient readers raise only for a file they cannot read at all
            failures += exc.problems
            merged.unread.append(UnreadFile(str(path), recording_id, exc.problems))
    if failures and not params.lenient:
        raise ImportFailed(failures)
    merged.excluded = _excluded(recordings, merged) if params.lenient else []
    if recordings and len(merged.excluded) == len(recordings):
        raise ImportFailed(failures or [ImportProblem(str(review_dir), "folder", "no recording has a reviewed frame")])
    return merged


def _read_one(path: Path, meta: RecordingMetadata, params: ReviewParams) -> ImportResult:
    """The reviewed CVAT or COCO file of one recording; every frame of it counts as reviewed."""
    if not path.is_file():
        raise ImportFailed(
            [
                ImportProblem(
                    str(path), f"recording {meta.recording_id}", f"no reviewed {params.format} file for this recording"
                )
            ]
        )
    if params.format == "cvat":
        result = read_cvat(path, meta, lenient=params.lenient, label_map=params.label_map)
    else:
        result = read_coco(
            path,
            {meta.recording_id: meta},
            default_recording=meta.recording_id,
            lenient=params.lenient,
            label_map=params.label_map,
        )
    result.reviewed_frames = {(meta.recording_id, f) for f in range(meta.frame_count)}
    return result


def _excluded(recordings: list[RecordingMetadata], merged: ReviewImport) -> list[ExcludedRecording]:
    """The recordings with no reviewed frame, each with why: the problems of its own file (CVAT,
    COCO), or that no Label Studio export read has a submitted task of it."""
    reviewed = {recording for recording, _ in merged.result.reviewed_frames or ()}
    own = {u.recording_id: u for u in merged.unread if u.recording_id is not None}
    unread = ", ".join(u.file for u in merged.unread)
    none_read = "no submitted task of it in the Label Studio exports read" + (
        f" (not read: {unread})" if unread else ""
    )
    return [
        ExcludedRecording(recording_id=r, file=own[r].file, reason=own[r].reason)
        if r in own
        else ExcludedRecording(recording_id=r, reason=none_read)
        for r in sorted(m.recording_id for m in recordings)
        if r not in reviewed
    ]


def _merge(into: ImportResult, result: ImportResult) -> None:
    into.instances += result.instances
    into.events += result.events
    into.problems += result.problems
    into.reviewed_frames = (into.reviewed_frames or set()) | (result.reviewed_frames or set())


def _event(e: ReviewedEvent) -> Event:
    digest = hashlib.sha1(f"{e.event_type}/{e.frame_index}/{e.end_frame_index}".encode()).hexdigest()[:10]
    return Event(
        event_id=f"{e.recording_id}/{e.event_type.value}/{digest}",
        recording_id=e.recording_id,
        event_type=e.event_type,
        frame_index=e.frame_index,
        end_frame_index=e.end_frame_index,
        recovery_kind=e.recovery_kind,
        termination=e.termination,
        source=e.source,
    )


def review_import(
    review_dir: Path, ingest_dir: Path, proposals_table: Path, out: Path, review: ReviewParams
) -> ReviewSummary:
    recordings = read_records(ingest_dir / "recordings.parquet", RecordingMetadata)
    imported = import_reviews(review_dir, recordings, review)
    result, left_out = imported.result, {e.recording_id for e in imported.excluded}
    seen = result.reviewed_frames or set()
    proposals = [p for p in read_records(proposals_table, Proposal) if (p.recording_id, p.frame_index) in seen]
    size = {m.recording_id: (m.height, m.width) for m in recordings}
    instances = review_annotations(result.instances, proposals, review, size)
    events = [_event(e) for e in result.events]
    with atomic_path(out) as tmp:
        tmp.mkdir()
        write_table(instances, InstanceAnnotation, tmp / "instances.parquet")
        write_table(events, Event, tmp / "events.parquet")
        write_table(
            [m for m in recordings if m.recording_id not in left_out], RecordingMetadata, tmp / "recordings.parquet"
        )
        write_table(imported.excluded, ExcludedRecording, tmp / "excluded.parquet")
        (tmp / "report.md").write_text(_report(instances, imported))
    return ReviewSummary(
        len(recordings),
        len(instances),
        len(events),
        dict(Counter(i.review_status.value for i in instances)),
        len(result.problems) + sum(len(u.problems) for u in imported.unread),
        sorted(left_out),
    )


def _report(instances: list[InstanceAnnotation], imported: ReviewImport) -> str:
    lines = [
        "# Review import",
        "",
        "| recording | accepted | edited | added | deleted | needs review |",
        "|---|---|---|---|---|---|",
    ]
    per: dict[str, Counter] = {}
    for i in instances:
        per.setdefault(i.recording_id, Counter())[i.review_status.value] += 1
        per[i.recording_id]["needs_review"] += i.needs_review
    for rec, c in sorted(per.items()):
        lines.append(
            f"| {rec} | {c['accepted']} | {c['edited']} | {c['added']} | {c['deleted']} | {c['needs_review']} |"
        )
    excluded, unread, problems = imported.excluded, imported.unread, imported.result.problems
    lines += ["", f"## Recordings left out of the dataset ({len(excluded)})", ""]
    lines += [f"- {e.recording_id}: " + (f"{e.file}: " if e.file else "") + e.reason for e in excluded] or ["none"]
    lines += ["", f"## Files not read, quarantined ({len(unread)})", ""]
    lines += [
        f"- {u.file} (" + (f"recording {u.recording_id}" if u.recording_id else "recordings unknown") + f"): {u.reason}"
        for u in unread
    ] or ["none"]
    lines += ["", f"## Quarantined or repaired elements ({len(problems)})", ""]
    lines += [f"- {p}" for p in problems] or ["none"]
    return "\n".join(lines) + "\n"
