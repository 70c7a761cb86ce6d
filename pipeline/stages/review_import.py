"""Review-import stage (SPEC §3.3): the annotators' reviewed files back into the pipeline.

Each recording's reviewed file (``review.dir``, format ``review.format``) is imported,
every instance matched to the proposals (accepted / edited / added / deleted, with IoU,
reviewer, review time and needs-review flag) and every event kept. Strict mode fails
listing every bad element (file, frame, element, reason); lenient mode quarantines them
into ``report.md`` and keeps every valid element.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from annotator.coco import read_coco
from annotator.cvat_import import read_cvat
from annotator.labelstudio import read_labelstudio_export
from annotator.matching import review_annotations
from annotator.review import ImportFailed, ImportProblem, ImportResult, ReviewedEvent
from pipeline.config import ReviewParams
from schemas.atomic import atomic_path
from schemas.records import Event, InstanceAnnotation, Proposal, RecordingMetadata
from schemas.tables import read_records, write_table

SUFFIX = {"cvat": ".xml", "coco": ".json"}  # one reviewed file per recording


@dataclass(frozen=True)
class ReviewSummary:
    recordings: int
    instances: int
    events: int
    statuses: dict[str, int]
    problems: int

    def __str__(self) -> str:
        status = ", ".join(f"{k} {v}" for k, v in sorted(self.statuses.items()))
        return (
            f"review import: {self.recordings} recordings, {self.instances} instances ({status}), "
            f"{self.events} events, {self.problems} problem(s) reported"
        )


def import_reviews(review_dir: Path, recordings: list[RecordingMetadata], params: ReviewParams) -> ImportResult:
    """Every reviewed file, imported and merged (strict unless ``params.lenient``).

    CVAT and COCO: one file per recording, ``<recording_id>.xml`` / ``.json``; a recording
    without one is an error. Label Studio: every ``*.json`` export in the folder.
    """
    merged, failures = ImportResult(), []
    by_id = {m.recording_id: m for m in recordings}
    if params.format == "labelstudio":
        files = sorted(review_dir.glob("*.json"))
        if not files:
            failures.append(ImportProblem(str(review_dir), "folder", "no Label Studio export (*.json) found"))
        for path in files:
            try:
                _merge(merged, read_labelstudio_export(path, by_id, lenient=params.lenient))
            except ImportFailed as exc:
                failures += exc.problems
    for meta in recordings if params.format != "labelstudio" else []:
        path = review_dir / f"{meta.recording_id}{SUFFIX[params.format]}"
        try:
            if not path.is_file():
                raise ImportFailed(
                    [
                        ImportProblem(
                            str(path),
                            f"recording {meta.recording_id}",
                            f"no reviewed {params.format} file for this recording",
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
            _merge(merged, result)
        except ImportFailed as exc:
            failures += exc.problems
    if failures:
        raise ImportFailed(failures)
    return merged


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
    seen = imported.reviewed_frames or set()
    proposals = [p for p in read_records(proposals_table, Proposal) if (p.recording_id, p.frame_index) in seen]
    size = {m.recording_id: (m.height, m.width) for m in recordings}
    instances = review_annotations(imported.instances, proposals, review, size)
    events = [_event(e) for e in imported.events]
    problems = imported.problems
    with atomic_path(out) as tmp:
        tmp.mkdir()
        write_table(instances, InstanceAnnotation, tmp / "instances.parquet")
        write_table(events, Event, tmp / "events.parquet")
        (tmp / "report.md").write_text(_report(instances, problems))
    return ReviewSummary(
        len(recordings),
        len(instances),
        len(events),
        dict(Counter(i.review_status.value for i in instances)),
        len(problems),
    )


def _report(instances: list[InstanceAnnotation], problems: list[ImportProblem]) -> str:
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
    lines += ["", f"## Quarantined or repaired elements ({len(problems)})", ""]
    lines += [f"- {p}" for p in problems] or ["none"]
    return "\n".join(lines) + "\n"
