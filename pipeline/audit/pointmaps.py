"""Audit of the point maps (SPEC §3.16): which views exist, who estimated them, and every stored map.

The views of each original episode must be those ``pipeline.core.pointmap_views.table_views`` gives
for its decisions, estimated by ``pointmaps.backend`` with the dataset's pointmaps parameters.
Each file is float16 (n, 4, 112, 112) with one view per index row; in each view M is 0 or 1,
XYZ are 0 where M is 0, Z is positive where M is 1, the valid fraction is the index's, and the
95th percentile of the valid Z is 1 (within ``audit.scale_tolerance``).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pipeline.audit.core import CheckResult, show
from pipeline.config import AuditParams, ExecutorParams, params_hash
from pipeline.core.dataset_layout import DatasetDir, pointmap_file
from pipeline.core.executor import map_episodes
from pipeline.core.pointmap_views import COLUMNS, table_views
from pipeline.pointmaps import SCALE_PERCENTILE, PointMap
from pipeline.rules.point_map_pack import MAP_SHAPE
from schemas.audit import AuditCheck, Violation
from schemas.pointmaps import PointMapIndex
from schemas.tables import read_records
from schemas.vocab import ORIGINAL


def _violation(table: str, episode: str, field: str, expected: str, found: str, row: str | None = None) -> Violation:
    return Violation(
        check=AuditCheck.POINTMAPS, table=table, episode=episode, row=row, field=field, expected=expected, found=found
    )


@dataclass(frozen=True)
class _FileJob:
    path: Path
    episode: str
    views: tuple[PointMapIndex, ...]
    tolerance: float


def _file_job(job: _FileJob) -> tuple[list[Violation], list[float]]:
    """One episode's file; returns its violations and the p95 of valid Z of each view with valid points."""
    table = pointmap_file(job.path.name)
    want = f"float16 {(len(job.views), *MAP_SHAPE)}"
    try:
        maps = np.load(job.path, mmap_mode="r")
    except (OSError, ValueError) as exc:
        return [_violation(table, job.episode, "array", want, f"unreadable ({exc})")], []
    if f"{maps.dtype} {tuple(maps.shape)}" != want:
        return [_violation(table, job.episode, "array", want, f"{maps.dtype} {tuple(maps.shape)}")], []
    out, p95s = [], []
    if sorted(v.index_in_file for v in job.views) != list(range(len(job.views))):
        out.append(_violation("pointmap_index", job.episode, "index_in_file", f"0..{len(job.views) - 1}", "a gap"))
        return out, p95s
    for v in job.views:
        values = np.asarray(maps[v.index_in_file])
        row = f"frame {v.frame_index}, view {v.index_in_file}"
        mask = values[3]
        valid = mask > 0
        if not np.isin(mask, (0, 1)).all():
            out.append(_violation(table, job.episode, "M", "0 or 1", show(sorted(set(mask.ravel().tolist()))[:5]), row))
        if np.any(values[:3][:, ~valid]):
            out.append(_violation(table, job.episode, "XYZ", "0 where M = 0", "non-zero", row))
        fraction = PointMap(values, v.scale).valid_fraction
        if fraction != v.valid_fraction:
            out.append(
                _violation("pointmap_index", job.episode, "valid_fraction", str(fraction), str(v.valid_fraction), row)
            )
        if not valid.any():
            continue
        z = values[2][valid].astype(np.float64)
        if (z <= 0).any():
            out.append(_violation(table, job.episode, "Z", "> 0 where M = 1", f"{int((z <= 0).sum())} cells <= 0", row))
        p95 = float(np.percentile(z, SCALE_PERCENTILE))
        p95s.append(p95)
        if abs(p95 - 1) > job.tolerance:
            expected = f"95th percentile of valid Z = 1 +- {job.tolerance}"
            out.append(_violation(table, job.episode, "scale", expected, f"{p95:.6f}", row))
    return out, p95s


def pointmap_check(ds: DatasetDir, params: AuditParams, executor: ExecutorParams) -> tuple[CheckResult, list[float]]:
    """Every view and file; returns the result and each view's p95 of valid Z (for the report)."""
    result = CheckResult()
    p = ds.params.pointmaps
    index = read_records(ds.layout.table("pointmap_index"), PointMapIndex)
    by_episode: dict[str, list[PointMapIndex]] = defaultdict(list)
    for v in index:
        by_episode[v.episode_id].append(v)
    originals = [("variant", "==", ORIGINAL)]
    decisions = pq.read_table(ds.layout.table("decisions"), columns=list(COLUMNS), filters=originals)
    expected = {e.episode_id: e.frames for e in table_views(decisions)}
    provenance = {"estimator": p.backend, "params_hash": params_hash(p)}
    for episode in sorted(set(expected) | set(by_episode)):
        views = by_episode.get(episode, [])
        frames = tuple(v.frame_index for v in views)
        if frames != expected.get(episode, ()):
            result.violations.append(
                _violation("pointmap_index", episode, "frame_index", show(expected.get(episode)), show(frames))
            )
        for name, value in provenance.items():
            if found := sorted({getattr(v, name) for v in views} - {value}):
                result.violations.append(_violation("pointmap_index", episode, name, value, show(found)))
        if files := sorted({v.file for v in views} - {f"{episode}.npy"}):
            result.violations.append(_violation("pointmap_index", episode, "file", f"{episode}.npy", show(files)))
    without_views = [e for e, frames in sorted(expected.items()) if not frames and e not in by_episode]
    jobs = [
        _FileJob(ds.layout.pointmap(episode), episode, tuple(views), params.scale_tolerance)
        for episode, views in [*sorted(by_episode.items()), *((e, []) for e in without_views)]
    ]
    p95s: list[float] = []
    for violations, values in map_episodes(_file_job, jobs, executor, "audit pointmaps"):
        result.violations += violations
        p95s += values
    referenced = {f"{e}.npy" for e in [*by_episode, *without_views]}
    for path in sorted(ds.layout.pointmaps_dir.glob("*")):
        if path.name not in referenced:
            result.violations.append(
                _violation(pointmap_file(path.name), path.stem, "file", "absent (no such episode)", "present")
            )
    result.checked["point-map views"] = len(index)
    result.checked["point-map files"] = len(jobs)
    return result, p95s
