"""Packing of per-view point maps into the geometry input of one decision step (SPEC §3.16).

The training loader and the robot loop both call :func:`pack_point_maps`, so both see the
same tensor for the same maps.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

VIEWS = 16
MAP_SHAPE = (4, 112, 112)  # [X, Y, Z, M] at 112 x 112


def sampled_indices(available: int, views: int = VIEWS) -> list[int]:
    """Which of ``available`` maps (time order) fill the ``views`` slots.

    With at least ``views`` maps: slot j takes map round(j (n - 1) / (views - 1)), halves
    rounded up, in exact integer arithmetic, so the first and last maps are always in and
    the indices strictly increase. With fewer: map 0 fills the first ``views - n`` slots,
    then maps 0 .. n - 1 follow in order.
    """
    if available < 1:
        raise ValueError("no point maps to pack")
    if views < 2:
        raise ValueError(f"views must be at least 2, got {views}")
    if available < views:
        return [0] * (views - available) + list(range(available))
    span = views - 1
    return [(2 * j * (available - 1) + span) // (2 * span) for j in range(views)]


def pack_point_maps(maps: Sequence[np.ndarray], views: int = VIEWS) -> np.ndarray:
    """Stack the completed maps available at a step into a (4, views, 112, 112) array.

    ``maps`` are per-view (4, 112, 112) float arrays [X, Y, Z, M] in time order, all of one
    dtype, which the result keeps; the views are chosen by :func:`sampled_indices`.
    """
    for i, m in enumerate(maps):
        if m.shape != MAP_SHAPE or not np.issubdtype(m.dtype, np.floating):
            raise ValueError(f"point map {i}: expected a float array of shape {MAP_SHAPE}, got {m.dtype} {m.shape}")
        if m.dtype != maps[0].dtype:
            raise ValueError(f"point map {i}: dtype {m.dtype} differs from map 0's {maps[0].dtype}")
    return np.stack([maps[i] for i in sampled_indices(len(maps), views)], axis=1)
