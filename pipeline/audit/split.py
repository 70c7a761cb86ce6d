"""Audit of the split (SPEC §3.14): the assignments re-derived from the seed, every decision in
its recording's split, and no recording in two splits."""

from __future__ import annotations

from typing import NamedTuple

import pyarrow.parquet as pq

from pipeline.audit.core import CheckResult, compare_records
from pipeline.core.dataset_layout import DatasetDir
from pipeline.core.split import SplitLeakageError, assign_splits, check_leakage
from schemas.audit import AuditCheck, Violation
from schemas.records import RecordingMetadata
from schemas.split import SplitAssignment
from schemas.tables import read_records
from schemas.vocab import Split


class _Placed(NamedTuple):
    """The decisions of one episode in one split (what ``check_leakage`` reads of a row)."""

    recording_id: str
    episode_id: str
    variant: str
    split: Split
    rows: int


def split_check(ds: DatasetDir) -> CheckResult:
    result = CheckResult()
    recordings = read_records(ds.layout.table("recordings"), RecordingMetadata)
    fractions = {s: getattr(ds.params.split, s.value) for s in Split}
    splits = assign_splits({m.recording_id: m.organ for m in recordings}, ds.params.split.seed, fractions)
    expected = [
        SplitAssignment(recording_id=m.recording_id, organ=m.organ, split=splits[m.recording_id]) for m in recordings
    ]
    result.violations += compare_records(
        AuditCheck.SPLIT,
        "split_assignments",
        None,
        expected,
        read_records(ds.layout.table("split_assignments"), SplitAssignment),
        key=lambda a: a.recording_id,
        where=lambda a: (None, f"recording {a.recording_id}"),
        fields=("organ", "split"),
    )

    columns = ["recording_id", "episode_id", "variant", "split"]
    groups = (
        pq.read_table(ds.layout.table("decisions"), columns=columns).group_by(columns).aggregate([("split", "count")])
    )
    placed = [
        _Placed(r, e, v, Split(s), n)
        for r, e, v, s, n in zip(*(groups.column(c).to_pylist() for c in [*columns, "split_count"]))
    ]
    for p in sorted(placed):
        if splits.get(p.recording_id) is not p.split:
            assigned = splits.get(p.recording_id)
            result.violations.append(
                Violation(
                    check=AuditCheck.SPLIT,
                    table="decisions",
                    episode=p.episode_id,
                    row=f"{p.rows} rows of recording {p.recording_id}",
                    field="split",
                    expected=str(assigned) if assigned else f"recording {p.recording_id} in the recordings table",
                    found=str(p.split),
                )
            )
    try:
        check_leakage(placed)
    except SplitLeakageError as exc:
        result.violations += [
            Violation(
                check=AuditCheck.SPLIT,
                table="decisions",
                field="split",
                expected="each recording and its variants in one split",
                found=line,
            )
            for line in str(exc).splitlines()[1:]
        ]
    result.checked["recordings assigned"] = len(recordings)
    result.checked["episodes placed"] = len({p.episode_id for p in placed})
    return result
