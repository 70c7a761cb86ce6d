"""``endocausal provenance``: the whole chain behind one sample (or one reviewed instance).

For a decision sample (episode, step): the raw files with their manifest sha256 (and whether
they still match), the recording; each instance the labels used with its proposal (backend,
model, checkpoint hash, prompt, score), its review (tool and format, reviewer, time, status,
IoU to the proposal) and its hull (for an augmented variant also the transformed hull); the
events the labels depend on; rule version and parameters; the augmentation variant and its
transform; the point-map estimator, checkpoint and the views packed at the step; and the code
version and parameters hash the dataset was built with. Everything is read from the dataset
directory (and the raw directory for the hash check), a recording's rows at a time.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.config import params_hash
from pipeline.core.augment import AugmentTransform, augmented_inputs
from pipeline.core.dataset_layout import PARAMS, DatasetDir, pointmap_file
from pipeline.core.labelling import read_episode_inputs
from pipeline.rules.point_map_pack import sampled_indices
from schemas.atomic import sha256_file
from schemas.augment import AugmentVariant
from schemas.errors import EndoCausalError
from schemas.pointmaps import PointMapIndex
from schemas.records import Event, Hull, InstanceAnnotation, ManifestEntry, Proposal, RecordingMetadata
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ORIGINAL

_DECISION_KEYS = ("episode_id", "recording_id", "variant", "split", "step", "frame_index", "is_transition")
_PROVENANCE_FIELDS = ("rule_version", "params_hash", "source_annotation_ids")
_HULL_FIELDS = ("hull", "centroid_x", "centroid_y", "area", "bbox")
_PROPOSAL_FIELDS = (
    "proposal_id",
    "backend",
    "model_id",
    "checkpoint_sha256",
    "prompt",
    "score",
    "params_hash",
    "frame_index",
    "track_id",
    "bbox",
    "area",
)
_REVIEW_FIELDS = ("source", "reviewer", "review_time", "review_status", "iou_to_proposal", "needs_review")
_EMBEDDED = "none: the embedded default"


class ProvenanceError(EndoCausalError, LookupError):
    """The sample or instance asked for is not in the dataset; the message says what is."""


def _one(records: Sequence[Any], what: str) -> Any:
    if not records:
        raise ProvenanceError(f"no {what}")
    return records[0]


def _raw_files(ds: DatasetDir, recording_id: str) -> list[dict[str, Any]]:
    """The manifest entries of a recording, each with what the raw file says now."""
    files = []
    for entry in read_records(ds.layout.table("manifest"), ManifestEntry, {"recording_id": recording_id}):
        path = ds.raw / entry.path
        check = "missing" if not path.is_file() else "ok" if sha256_file(path) == entry.sha256 else "sha256 differs"
        files.append({**entry.model_dump(mode="json", exclude={"recording_id"}), "raw_file": f"{path}: {check}"})
    return files


def _recording_metadata(ds: DatasetDir, recording_id: str) -> RecordingMetadata:
    found = read_records(ds.layout.table("recordings"), RecordingMetadata, {"recording_id": recording_id})
    return _one(found, f"recording {recording_id} in {ds.layout.table('recordings')}")


def _recording(ds: DatasetDir, recording_id: str) -> dict[str, Any]:
    meta = _recording_metadata(ds, recording_id)
    return {
        **meta.model_dump(mode="json", include={"recording_id", "organ", "source", "device", "generator"}),
        "size": f"{meta.width}x{meta.height} at {meta.fps} fps, {meta.frame_count} frames",
        "files": _raw_files(ds, recording_id),
    }


def _augmented_hulls(ds: DatasetDir, variant: AugmentVariant, frame: int) -> dict[str, Hull]:
    """The variant's hulls on ``frame``, moved as the augment stage moves them (the whole episode at once)."""
    meta = _recording_metadata(ds, variant.recording_id)
    tables = ds.layout.tables_dir
    inputs = augmented_inputs(
        read_episode_inputs(meta, ds.layout.table("hulls"), tables, tables),
        AugmentTransform.from_record(variant),
        ds.params.labels.tau_a,
    )
    return {h.annotation_id: h for h in inputs.hulls if h.frame_index == frame}


def _instances(
    ds: DatasetDir, recording_id: str, frame: int, ids: Sequence[str], moved: Mapping[str, Hull] | None
) -> list[dict[str, Any]]:
    """Review, proposal and hull of each annotation id on one frame, in ``ids`` order; ``moved``:
    the augmented variant's hulls."""
    where = {"recording_id": recording_id, "frame_index": frame}
    instances = {a.annotation_id: a for a in read_records(ds.layout.table("instances"), InstanceAnnotation, where)}
    hulls = {h.annotation_id: h for h in read_records(ds.layout.table("hulls"), Hull, where)}
    proposals = {p.proposal_id: p for p in read_records(ds.layout.table("proposals"), Proposal, where)}
    out = []
    for annotation_id in ids:
        a = instances.get(annotation_id)
        if a is None:
            raise ProvenanceError(f"{ds.layout.table('instances')}: no annotation {annotation_id} on frame {frame}")
        proposal = proposals.get(a.proposal_id) if a.proposal_id else None
        entry: dict[str, Any] = {
            "annotation_id": a.annotation_id,
            "class": a.instance_class.value,
            "track_id": a.track_id,
            "frame_index": a.frame_index,
            "opening_shape": a.opening_shape.value if a.opening_shape else None,
            "review": a.model_dump(mode="json", include=set(_REVIEW_FIELDS)),
            "proposal": _proposal(proposal) if proposal else None,
        }
        entry["review"]["tool_format"] = entry["review"].pop("source")
        hull = hulls.get(annotation_id)
        entry["hull"] = hull.model_dump(mode="json", include=set(_HULL_FIELDS)) if hull else None
        if moved is not None:
            augmented = moved.get(annotation_id)
            entry["augmented_hull"] = (
                augmented.model_dump(mode="json", include=set(_HULL_FIELDS)) if augmented else None
            )
        out.append(entry)
    return out


def _proposal(p: Proposal) -> dict[str, Any]:
    entry = p.model_dump(mode="json", include=set(_PROPOSAL_FIELDS))
    if entry["checkpoint_sha256"] is None:
        entry["checkpoint_sha256"] = f"{_EMBEDDED} {p.backend.value} proposer (no checkpoint)"
    return entry


def _events(ds: DatasetDir, d: SplitDecision) -> list[dict[str, Any]]:
    """The events at or before the end of the sample's decision interval (the labels depend on no later one)."""
    end = d.frame_index + (0 if d.is_transition else ds.params.labels.stride - 1)
    events = read_records(ds.layout.table("events"), Event, {"recording_id": d.recording_id})
    return [
        e.model_dump(mode="json", exclude={"recording_id"}, exclude_none=True) for e in events if e.frame_index <= end
    ]


def _pointmaps(ds: DatasetDir, d: SplitDecision) -> dict[str, Any]:
    """The views the decision's geometry uses (its ``geometry_frames``, by the geometry rule)."""
    used = set(d.geometry_frames)
    index = read_records(ds.layout.table("pointmap_index"), PointMapIndex, {"episode_id": d.episode_id})
    views = [v for v in index if v.frame_index in used]
    entry: dict[str, Any] = {"geometry_available": d.geometry_available, "views_used": len(views)}
    if not views:
        entry["note"] = (
            "no point maps: reconstruction was OFF before this decision, its first request had not "
            "returned, or the episode is an augmented variant"
        )
        return entry
    first = views[0]
    entry.update(
        {
            "estimator": first.estimator,
            "model_id": first.model_id,
            "checkpoint_sha256": first.checkpoint_sha256 or f"{_EMBEDDED} {first.estimator} estimator (no checkpoint)",
            "params_hash": first.params_hash,
            "file": pointmap_file(first.file),
            "view_frames": [v.frame_index for v in views],
            "packed_view_frames": [views[i].frame_index for i in sampled_indices(len(views))],
        }
    )
    return entry


def _code(ds: DatasetDir) -> dict[str, Any]:
    info = ds.info
    return {
        "code_version": info.get("code_version"),
        "dataset_version": info.get("version"),
        "params_hash": info.get("params_hash"),
        "built_by": f"DVC stage assemble (dvc.yaml, dvc.lock); parameters in {PARAMS}",
    }


def _decision(ds: DatasetDir, episode: str, step: int, transition: bool) -> SplitDecision:
    rows = read_records(ds.layout.table("decisions"), SplitDecision, {"episode_id": episode, "step": step})
    chosen = [d for d in rows if d.is_transition == transition]
    if chosen:
        return chosen[0]
    if rows:
        if transition:
            raise ProvenanceError(f"episode {episode} step {step} has no transition sample (omit --transition)")
        raise ProvenanceError(f"episode {episode} step {step} has only a transition sample (pass --transition)")
    steps = pq.read_table(ds.layout.table("decisions"), columns=["step"], filters=[("episode_id", "==", episode)])
    if not steps.num_rows:
        raise ProvenanceError(f"{ds.layout.table('decisions')}: no episode {episode}")
    low, high = pc.min_max(steps.column("step")).values()
    raise ProvenanceError(f"episode {episode} has no step {step} (steps {low} to {high})")


def sample_provenance(
    ds: DatasetDir, episode: str, step: int, transition: bool = False, instance: str | None = None
) -> dict[str, Any]:
    """The chain of one decision sample; ``instance`` narrows it to one of the instances it used."""
    d = _decision(ds, episode, step, transition)
    ids = d.source_annotation_ids
    if instance is not None:
        if instance not in ids:
            raise ProvenanceError(f"episode {episode} step {step} does not use instance {instance}: it uses {ids}")
        ids = [instance]
    variant = None
    if d.variant != ORIGINAL:
        where = {"episode_id": d.episode_id}
        variant = _one(
            read_records(ds.layout.table("augment_variants"), AugmentVariant, where), f"variant {d.episode_id}"
        )
    labels = d.model_dump(mode="json", exclude={*_DECISION_KEYS, *_PROVENANCE_FIELDS})
    return {
        "sample": {**d.model_dump(mode="json", include=set(_DECISION_KEYS)), "labels": labels},
        "recording": _recording(ds, d.recording_id),
        "instances": _instances(
            ds, d.recording_id, d.frame_index, ids, _augmented_hulls(ds, variant, d.frame_index) if variant else None
        ),
        "events": _events(ds, d),
        "rules": {
            "rule_version": d.rule_version,
            "params_hash": d.params_hash,
            "params_hash_matches_meta_params": d.params_hash == params_hash(ds.params.labels),
            "params": ds.params.labels.model_dump(mode="json"),
        },
        "augmentation": variant.model_dump(mode="json") if variant else {"variant": ORIGINAL},
        "pointmaps": _pointmaps(ds, d),
        "code": _code(ds),
    }


def instance_provenance(ds: DatasetDir, annotation_id: str) -> dict[str, Any]:
    """The chain of one reviewed instance and every sample whose labels used it."""
    found = read_records(ds.layout.table("instances"), InstanceAnnotation, {"annotation_id": annotation_id})
    a = _one(found, f"annotation {annotation_id} in {ds.layout.table('instances')}")
    columns = ["episode_id", "step", "frame_index", "is_transition", "split", "source_annotation_ids"]
    where = [("recording_id", "==", a.recording_id), ("frame_index", "==", a.frame_index)]
    rows = pq.read_table(ds.layout.table("decisions"), columns=columns, filters=where).to_pylist()
    used_by = [{k: r[k] for k in columns[:-1]} for r in rows if annotation_id in r["source_annotation_ids"]]
    return {
        "instance": _instances(ds, a.recording_id, a.frame_index, [annotation_id], None)[0],
        "used_by": used_by,
        "recording": _recording(ds, a.recording_id),
        "code": _code(ds),
    }


def format_provenance(document: Mapping[str, Any], indent: int = 0) -> str:
    """The provenance document as indented ``key: value`` text, sections and list items nested."""
    pad = "  " * indent
    lines = []
    for key, value in document.items():
        if isinstance(value, Mapping):
            lines += [f"{pad}{key}:", format_provenance(value, indent + 1)]
        elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
            lines.append(f"{pad}{key}:")
            for item in value:
                text = format_provenance(item, indent + 2)
                lines.append(f"{pad}  - {text.lstrip()}")
        else:
            lines.append(f"{pad}{key}: {_scalar(value)}")
    return "\n".join(line for line in lines if line)


def _scalar(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        if any(isinstance(v, list | Mapping) for v in value):
            return json.dumps(value)
        return ", ".join(_scalar(v) for v in value) if value else "none"
    return str(value)
