"""Audit of every label by re-deriving it with the pipeline's own code (never a second copy of a rule).

- events: each recording's timeline validated by ``rules.timeline.episode_timeline`` (SPEC §3.5);
- review: each reviewed instance's proposal exists on its frame, and its IoU and status are
  what ``annotator.matching`` gives; hulls: ``pipeline.core.hulls.recording_hulls`` of the instances;
- labels: each original episode relabelled by ``pipeline.core.labelling.label_episode`` from the
  stored hulls, events, command log and opening shapes, compared row by row and field by field;
- augment: each training recording's variants re-drawn from their seeds
  (``AugmentTransform.draw``) and compared with the stored transforms, and each stored variant
  relabelled from its stored transform (``augmented_inputs``, then ``label_episode``).

Episodes and recordings are audited in parallel by ``pipeline.core.executor.map_episodes``.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from annotator.matching import proposal_iou, review_status
from pipeline.audit.core import CheckResult, compare_records
from pipeline.config import ExecutorParams, LabelParams, ReviewParams
from pipeline.core.augment import AugmentTransform, augmented_inputs, train_recordings, variant_id, variant_seed
from pipeline.core.dataset_layout import DatasetDir
from pipeline.core.executor import map_episodes
from pipeline.core.hulls import recording_hulls
from pipeline.core.labelling import episode_id, label_episode, read_episode_inputs
from pipeline.core.raw_layout import VIDEO
from pipeline.core.video import iter_video_frames
from pipeline.rules.opening_shape import OpeningShapeError
from pipeline.rules.timeline import TimelineError, episode_timeline
from schemas.audit import AuditCheck, Violation
from schemas.augment import AugmentVariant
from schemas.records import Decision, Episode, Event, Hull, InstanceAnnotation, Proposal, RecordingMetadata
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ORIGINAL, ReviewStatus

_DECISION_FIELDS = tuple(Decision.model_fields)
_EPISODE_FIELDS = tuple(Episode.model_fields)


def events_check(ds: DatasetDir) -> tuple[CheckResult, set[str]]:
    """Every recording's timeline; returns the result and the recordings whose timeline is invalid."""
    result = CheckResult()
    by_recording: dict[str, list[Event]] = defaultdict(list)
    for event in read_records(ds.layout.table("events"), Event):
        by_recording[event.recording_id].append(event)
    recordings = {m.recording_id for m in read_records(ds.layout.table("recordings"), RecordingMetadata)}
    broken = set()
    for recording in sorted(recordings):
        try:
            episode_timeline(episode_id(recording), by_recording.get(recording, []))
        except TimelineError as exc:
            broken.add(recording)
            result.violations.append(
                Violation(
                    check=AuditCheck.EVENTS,
                    table="events",
                    episode=episode_id(recording),
                    field="timeline",
                    expected="the SPEC 3.5 events, once each, in order",
                    found=str(exc),
                )
            )
    for recording in sorted(set(by_recording) - recordings):
        result.violations.append(
            Violation(
                check=AuditCheck.EVENTS,
                table="events",
                episode=episode_id(recording),
                field="recording_id",
                expected="a recording of the recordings table",
                found=f"{len(by_recording[recording])} events of unknown recording {recording}",
            )
        )
    result.checked["events"] = sum(len(v) for v in by_recording.values())
    result.checked["timelines"] = len(recordings)
    return result, broken


@dataclass(frozen=True)
class _ReviewJob:
    metadata: RecordingMetadata
    tables: Path
    review: ReviewParams


def _review_job(job: _ReviewJob) -> tuple[list[Violation], int]:
    """One recording: instances against their proposals, hulls against the instances."""
    rec, eid = job.metadata.recording_id, episode_id(job.metadata.recording_id)
    where = {"recording_id": rec}
    instances = read_records(job.tables / "instances.parquet", InstanceAnnotation, where)
    proposals = {p.proposal_id: p for p in read_records(job.tables / "proposals.parquet", Proposal, where)}
    out = []
    for a in instances:
        if a.proposal_id is None:
            continue

        def violation(field: str, expected: str, found: str, a: InstanceAnnotation = a) -> Violation:
            return Violation(
                check=AuditCheck.REVIEW,
                table="instances",
                episode=eid,
                row=f"frame {a.frame_index}, annotation {a.annotation_id}",
                field=field,
                expected=expected,
                found=found,
            )

        proposal = proposals.get(a.proposal_id)
        if proposal is None:
            out.append(violation("proposal_id", f"{a.proposal_id} in the proposals table", "missing"))
            continue
        if (proposal.frame_index, proposal.instance_class) != (a.frame_index, a.instance_class):
            out.append(
                violation(
                    "proposal_id",
                    f"a {a.instance_class} proposal on frame {a.frame_index}",
                    f"a {proposal.instance_class} proposal on frame {proposal.frame_index}",
                )
            )
            continue
        if a.iou_to_proposal is None:
            continue
        iou = round(float(proposal_iou([a.polygon], [proposal], job.metadata.height, job.metadata.width)[0, 0]), 6)
        if iou != a.iou_to_proposal:
            out.append(violation("iou_to_proposal", str(iou), str(a.iou_to_proposal)))
        status = review_status(iou, a.review_status is ReviewStatus.DELETED, job.review)
        if status is not a.review_status:
            out.append(violation("review_status", str(status), str(a.review_status)))
    out += compare_records(
        AuditCheck.HULLS,
        "hulls",
        eid,
        recording_hulls(job.tables / "instances.parquet", rec).hulls,
        read_records(job.tables / "hulls.parquet", Hull, where),
        key=lambda h: h.annotation_id,
        where=lambda h: (None, f"frame {h.frame_index}, annotation {h.annotation_id}"),
        fields=tuple(Hull.model_fields),
    )
    return out, len(instances)


def review_check(ds: DatasetDir, executor: ExecutorParams) -> CheckResult:
    """Reviewed instances and their hulls, one recording per worker."""
    result = CheckResult()
    recordings = read_records(ds.layout.table("recordings"), RecordingMetadata)
    jobs = [_ReviewJob(m, ds.layout.tables_dir, ds.params.review) for m in recordings]
    for violations, instances in map_episodes(_review_job, jobs, executor, "audit review"):
        result.violations += violations
        result.checked["reviewed instances"] += instances
    result.checked["hulls re-derived"] = pq.read_metadata(ds.layout.table("hulls")).num_rows
    return result


@dataclass(frozen=True)
class _LabelJob:
    metadata: RecordingMetadata
    variant: AugmentVariant | None  # None: the original episode
    tables: Path
    labels: LabelParams
    video: Path | None = None  # the raw video, for a variant whose frames were written (augment.write_frames)


def _written_frames(
    variant: AugmentVariant, dataset: Path, video: Path, eid: str, strides: list[tuple[int, int]]
) -> list[Violation]:
    """A variant's pre-rendered stride frames ((frame, step) in order) against the raw frames
    re-rendered by its stored transform."""

    def violation(expected: str, found: str, step: int | None = None, frame: int | None = None) -> list[Violation]:
        row = None if frame is None else f"frame {frame}"
        return [
            Violation(
                check=AuditCheck.AUGMENT,
                table="augment_variants",
                episode=eid,
                step=step,
                row=row,
                field="frames_path",
                expected=expected,
                found=found,
            )
        ]

    transform = AugmentTransform.from_record(variant)
    try:
        stored = np.load(dataset / str(variant.frames_path), mmap_mode="r")
    except (OSError, ValueError) as exc:
        return violation(f"a readable .npy at {variant.frames_path}", str(exc))
    shape = (len(strides), transform.height, transform.width, 3)
    if stored.shape != shape or stored.dtype != np.uint8:
        return violation(f"uint8 {shape}", f"{stored.dtype} {stored.shape}")
    rows = {frame: (i, step) for i, (frame, step) in enumerate(strides)}
    frames = itertools.islice(iter_video_frames(video), strides[-1][0] + 1 if strides else 0)
    for index, rgb in enumerate(frames):
        if index in rows and not np.array_equal(stored[rows[index][0]], transform.image(rgb)):
            return violation("the raw frame rendered by the stored transform", "other pixels", rows[index][1], index)
    return []


def _label_job(job: _LabelJob) -> tuple[list[Violation], int]:
    """One episode relabelled and compared with its stored decisions and episode row."""
    meta, tables = job.metadata, job.tables
    check = AuditCheck.LABELS if job.variant is None else AuditCheck.AUGMENT
    variant = ORIGINAL if job.variant is None else job.variant.variant
    eid = episode_id(meta.recording_id, variant)
    inputs = read_episode_inputs(meta, tables / "hulls.parquet", tables, tables)
    try:
        if job.variant is not None:
            inputs = augmented_inputs(inputs, AugmentTransform.from_record(job.variant), job.labels.tau_a)
        decisions, episode = label_episode(inputs, job.labels, variant)
    except OpeningShapeError as exc:
        expected = "one opening shape per episode (SPEC 3.11)"
        return [
            Violation(
                check=check, table="instances", episode=eid, field="opening_shape", expected=expected, found=str(exc)
            )
        ], 0
    except ValueError as exc:  # e.g. a stored transform for another frame size
        table = "decisions" if job.variant is None else "augment_variants"
        return [
            Violation(check=check, table=table, episode=eid, field="labels", expected="re-derivable", found=str(exc))
        ], 0
    stored = read_records(tables / "decisions.parquet", SplitDecision, {"episode_id": eid})
    out = compare_records(
        check,
        "decisions",
        eid,
        decisions,
        stored,
        key=lambda d: (d.frame_index, d.is_transition),
        where=lambda d: (d.step, f"frame {d.frame_index}" + (", transition" if d.is_transition else "")),
        fields=_DECISION_FIELDS,
    )
    out += compare_records(
        check,
        "episodes",
        eid,
        [episode],
        read_records(tables / "episodes.parquet", Episode, {"episode_id": eid}),
        key=lambda e: e.episode_id,
        where=lambda e: (None, None),
        fields=_EPISODE_FIELDS,
    )
    if job.variant is not None and job.video is not None:
        strides = [(d.frame_index, d.step) for d in decisions if not d.is_transition]
        out += _written_frames(job.variant, tables.parent, job.video, eid, strides)
    return out, len(decisions)


def _variant_check(ds: DatasetDir) -> tuple[CheckResult, list[AugmentVariant]]:
    """The stored variants against those re-drawn from (augment.seed, recording, index)."""
    p = ds.params.augment
    recordings = {m.recording_id: m for m in read_records(ds.layout.table("recordings"), RecordingMetadata)}
    stored = read_records(ds.layout.table("augment_variants"), AugmentVariant)
    frames_path = {v.episode_id: v.frames_path for v in stored}
    pairs: dict[str, tuple[list[AugmentVariant], list[AugmentVariant]]] = defaultdict(lambda: ([], []))
    for r in train_recordings(ds.layout.table("split_assignments")):
        if (m := recordings.get(r)) is None:
            continue  # the split check reports an assignment of an unknown recording
        for i in range(1, p.variants + 1):
            transform = AugmentTransform.draw(variant_id(i), variant_seed(p.seed, r, i), p, m.width, m.height)
            eid = episode_id(r, transform.variant)
            pairs[eid][0].append(transform.record(r, frames_path.get(eid)))
    for v in stored:
        pairs[v.episode_id][1].append(v)
    result = CheckResult()
    for eid, (expected, found) in sorted(pairs.items()):
        result.violations += compare_records(
            AuditCheck.AUGMENT,
            "augment_variants",
            eid,
            expected,
            found,
            key=lambda v: v.episode_id,
            where=lambda v: (None, None),
            fields=tuple(AugmentVariant.model_fields),
        )
    result.checked["variants re-drawn"] = len(stored)
    return result, [v for v in stored if v.recording_id in recordings]


def labels_check(ds: DatasetDir, executor: ExecutorParams, broken: set[str]) -> CheckResult:
    """Every episode's labels re-derived (originals: labels, variants: augment), skipping the
    recordings whose timeline is invalid (the events check reports those)."""
    recordings = {m.recording_id: m for m in read_records(ds.layout.table("recordings"), RecordingMetadata)}
    result, variants = _variant_check(ds)
    tables = ds.layout.tables_dir
    jobs = [_LabelJob(recordings[r], None, tables, ds.params.labels) for r in sorted(recordings) if r not in broken]
    jobs += [
        _LabelJob(
            recordings[v.recording_id],
            v,
            tables,
            ds.params.labels,
            ds.raw / v.recording_id / VIDEO if v.frames_path else None,
        )
        for v in variants
        if v.recording_id not in broken
    ]
    for violations, rows in map_episodes(_label_job, jobs, executor, "audit labels"):
        result.violations += violations
        result.checked["decisions re-derived"] += rows
    result.checked["episodes re-derived"] = len(jobs)

    audited = {episode_id(j.metadata.recording_id, j.variant.variant if j.variant else ORIGINAL) for j in jobs}
    for table in ("decisions", "episodes"):
        keys = pq.read_table(ds.layout.table(table), columns=["episode_id", "recording_id"])
        keys = keys.filter(pc.invert(pc.is_in(keys.column("recording_id"), pa.array(sorted(broken), pa.string()))))
        for eid in sorted(set(keys.column("episode_id").to_pylist()) - audited):
            result.violations.append(
                Violation(
                    check=AuditCheck.LABELS,
                    table=table,
                    episode=eid,
                    field="episode_id",
                    expected="an original episode or a stored augment variant",
                    found="rows of an episode nothing derives",
                )
            )
    return result
