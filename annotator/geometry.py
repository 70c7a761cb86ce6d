"""The one check every imported polygon goes through, whatever tool wrote it."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from annotator.review import ImportProblem

BORDER_TOLERANCE_PX = 0.5  # tools write edge points at 0 and at the image size


def checked_polygon(
    points: np.ndarray, width: int, height: int, file: str, element: str, frame_index: int | None
) -> tuple[np.ndarray | None, ImportProblem | None]:
    """A valid (k, 2) polygon, or None with the reason; self-intersections are repaired
    with shapely's make_valid (the largest part is kept) and reported."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)

    def problem(reason: str, repaired: bool = False) -> ImportProblem:
        return ImportProblem(file, element, reason, frame_index, repaired)

    if len(pts) < 3:
        return None, problem(f"polygon has {len(pts)} point(s), needs at least 3")
    if not np.isfinite(pts).all():
        return None, problem("polygon has non-finite coordinates")
    lo, hi = -BORDER_TOLERANCE_PX, np.array([width, height]) + BORDER_TOLERANCE_PX
    outside = (pts < lo).any(axis=1) | (pts > hi).any(axis=1)
    if outside.any():
        x, y = pts[np.argmax(outside)]
        return None, problem(f"point ({x:g}, {y:g}) lies outside the {width}x{height} image")
    polygon = Polygon(pts)
    if polygon.is_valid:
        return (pts, None) if polygon.area > 0 else (None, problem("polygon has zero area"))
    repaired = shapely.make_valid(polygon)
    parts = [g for g in getattr(repaired, "geoms", [repaired]) if isinstance(g, Polygon) and g.area > 0]
    if not parts:
        return None, problem("self-intersecting polygon has no area after repair")
    largest = max(parts, key=lambda g: g.area)
    fixed = np.asarray(largest.exterior.coords)[:-1]
    return fixed, problem(
        f"self-intersecting polygon repaired with make_valid "
        f"(kept the largest of {len(parts)} part(s), area {largest.area:.1f} px)",
        repaired=True,
    )
