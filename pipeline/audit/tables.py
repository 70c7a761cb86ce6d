"""Audit of the tables as files: each against its schema, info.json against them, the stored frames."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pyarrow.parquet as pq

from pipeline.audit.core import CheckResult, compare_records, show
from pipeline.config import dataset_params_hash
from pipeline.core.dataset_layout import INFO, DatasetDir, dataset_counts, frame_locations, frames_file
from pipeline.core.labelling import episode_id
from schemas.audit import AuditCheck, Violation
from schemas.dataset import DATASET_TABLES, FrameLocation
from schemas.records import RecordingMetadata
from schemas.split import SplitAssignment
from schemas.tables import SchemaValidationError, read_records, read_table
from schemas.vocab import Split


def schema_check(ds: DatasetDir) -> tuple[CheckResult, set[str]]:
    """Every table of ``DATASET_TABLES`` present and valid against its record model (every row);
    returns the result and the names of the valid tables."""
    result = CheckResult()
    valid = set()
    for name, model in DATASET_TABLES.items():
        path = ds.layout.table(name)
        contract = f"{model.SCHEMA_NAME} {model.SCHEMA_VERSION}"
        if not path.is_file():
            found = "missing"
        else:
            try:
                result.checked["table rows"] += read_table(path, model).num_rows
                valid.add(name)
                continue
            except SchemaValidationError as exc:
                found = str(exc)
        result.violations.append(
            Violation(check=AuditCheck.SCHEMA, table=name, field="table", expected=contract, found=found)
        )
    result.checked["tables"] = len(DATASET_TABLES)
    for path in sorted(ds.layout.tables_dir.glob("*")):
        if path.suffix != ".parquet" or path.stem not in DATASET_TABLES:
            result.violations.append(
                Violation(
                    check=AuditCheck.SCHEMA, table=path.name, field="table", expected="absent", found="an unknown file"
                )
            )
    return result, valid


def info_check(ds: DatasetDir) -> CheckResult:
    """meta/info.json's counts, splits, parameters hash and version against the tables and meta/params.json."""
    result = CheckResult()
    variants = pq.read_table(ds.layout.table("episodes"), columns=["variant"]).column("variant").to_pylist()
    splits = pq.read_table(ds.layout.table("decisions"), columns=["split"]).column("split").to_pylist()
    assignments = read_records(ds.layout.table("split_assignments"), SplitAssignment)
    expected = {
        "counts": dataset_counts(
            pq.read_metadata(ds.layout.table("recordings")).num_rows,
            variants,
            splits,
            pq.read_metadata(ds.layout.table("frames_index")).num_rows,
            pq.read_metadata(ds.layout.table("pointmap_index")).num_rows,
        ),
        "splits": {s.value: sorted(a.recording_id for a in assignments if a.split is s) for s in Split},
        "params_hash": dataset_params_hash(ds.params),
        "version": ds.params.assemble.version,
    }
    for key, value in expected.items():
        if ds.info.get(key) != value:
            result.violations.append(
                Violation(
                    check=AuditCheck.INFO,
                    table=INFO,
                    field=key,
                    expected=show(value),
                    found=show(ds.info.get(key)),
                )
            )
    if not ds.info.get("code_version"):
        result.violations.append(
            Violation(
                check=AuditCheck.INFO,
                table=INFO,
                field="code_version",
                expected="a git commit",
                found="none",
            )
        )
    result.checked["info fields"] = len(expected) + 1
    return result


def frames_check(ds: DatasetDir) -> CheckResult:
    """The frames index is every decision's (recording, frame), and each frames/<recording>.npy has its shape."""
    result = CheckResult()
    decisions = pq.read_table(ds.layout.table("decisions"), columns=["recording_id", "frame_index"])
    used: dict[str, set[int]] = defaultdict(set)
    for recording, frame in zip(
        decisions.column("recording_id").to_pylist(), decisions.column("frame_index").to_pylist()
    ):
        used[recording].add(frame)
    recordings = read_records(ds.layout.table("recordings"), RecordingMetadata)
    expected = frame_locations({m.recording_id: sorted(used[m.recording_id]) for m in recordings})
    stored = read_records(ds.layout.table("frames_index"), FrameLocation)
    result.violations += compare_records(
        AuditCheck.FRAMES,
        "frames_index",
        None,
        expected,
        stored,
        key=lambda f: (f.recording_id, f.frame_index),
        where=lambda f: (None, f"recording {f.recording_id}, frame {f.frame_index}"),
        fields=("file", "row"),
    )
    for m in recordings:
        file = frames_file(m.recording_id)
        want = (len(used[m.recording_id]), m.height, m.width, 3)
        try:
            frames = np.load(ds.layout.path(file), mmap_mode="r")
            found = f"{frames.dtype} {tuple(frames.shape)}"
        except (OSError, ValueError) as exc:
            found = f"unreadable ({exc})"
        if found != f"uint8 {want}":
            result.violations.append(
                Violation(
                    check=AuditCheck.FRAMES,
                    table=file,
                    episode=episode_id(m.recording_id),
                    field="array",
                    expected=f"uint8 {want}",
                    found=found,
                )
            )
    result.checked["stored frames"] = len(stored)
    return result
