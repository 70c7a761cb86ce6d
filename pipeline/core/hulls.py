"""Convex hulls (SPEC §3.4): every reviewed instance polygon becomes a convex hull.

The geometry is computed with shapely's array functions over a whole batch of polygons at
once. Deleted instances (proposals the reviewer rejected) get no hull; a hull with zero
area (collinear or repeated points) is dropped and reported by annotation id.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from schemas.records import Hull, InstanceAnnotation
from schemas.tables import read_records
from schemas.vocab import ReviewStatus


def convex_hulls(annotations: Sequence[InstanceAnnotation]) -> list[Hull]:
    """The convex hull of every non-deleted annotation, in input order, zero-area hulls dropped."""
    kept = [a for a in annotations if a.review_status is not ReviewStatus.DELETED]
    if not kept:
        return []
    counts = np.fromiter((len(a.polygon) for a in kept), dtype=np.int64, count=len(kept))
    coords = np.array([point for a in kept for point in a.polygon], dtype=np.float64)
    rings = shapely.linearrings(coords, indices=np.repeat(np.arange(len(kept)), counts))
    hulls = shapely.orient_polygons(shapely.convex_hull(shapely.polygons(rings)), exterior_cw=False)
    area = shapely.area(hulls)
    valid = (shapely.get_type_id(hulls) == shapely.GeometryType.POLYGON) & (area > 0)
    if not valid.any():
        return []
    hulls = hulls[valid]
    exteriors = shapely.get_exterior_ring(hulls)
    centroids = shapely.centroid(hulls)
    bounds = shapely.bounds(hulls)
    points = _open_rings(exteriors)
    return [
        Hull(
            annotation_id=a.annotation_id,
            recording_id=a.recording_id,
            frame_index=a.frame_index,
            instance_class=a.instance_class,
            track_id=a.track_id,
            hull=ring,
            centroid_x=cx,
            centroid_y=cy,
            area=hull_area,
            bbox=[x0, y0, x1 - x0, y1 - y0],
            needs_review=a.needs_review,
            review_status=a.review_status,
        )
        for a, ring, cx, cy, hull_area, (x0, y0, x1, y1) in zip(
            itertools.compress(kept, valid),
            points,
            shapely.get_x(centroids).tolist(),
            shapely.get_y(centroids).tolist(),
            area[valid].tolist(),
            bounds.tolist(),
        )
    ]


def _open_rings(rings: np.ndarray) -> list[list[list[float]]]:
    """Each closed ring's coordinates as ``[[x, y], ...]`` without the repeated closing point."""
    counts = shapely.get_num_coordinates(rings)
    coords = np.delete(shapely.get_coordinates(rings), np.cumsum(counts) - 1, axis=0)
    return [part.tolist() for part in np.split(coords, np.cumsum(counts - 1)[:-1])]


@dataclass(frozen=True)
class RecordingHulls:
    """One recording's hulls, with what got none."""

    hulls: list[Hull]
    deleted: int
    degenerate: list[str]


def recording_hulls(instances_table: Path, recording_id: str) -> RecordingHulls:
    """Read and validate one recording's instances (only its row groups) and compute their hulls."""
    annotations = read_records(instances_table, InstanceAnnotation, where={"recording_id": recording_id})
    hulls = convex_hulls(annotations)
    with_hull = {h.annotation_id for h in hulls}
    reviewed = [a for a in annotations if a.review_status is not ReviewStatus.DELETED]
    return RecordingHulls(
        hulls,
        deleted=len(annotations) - len(reviewed),
        degenerate=[a.annotation_id for a in reviewed if a.annotation_id not in with_hull],
    )
