"""Per-view point maps (SPEC §3.16): the depth-estimator interface and the [X, Y, Z, M] map.

A backend (:class:`DepthEstimator`) turns RGB frames into z-depth with a validity mask;
:func:`point_map` turns one such view into the stored map. :func:`load_estimator` picks the
backend named by ``pointmaps.backend``: ``photometric``, the embedded default
(:mod:`pipeline.pointmaps.photometric`), or any other name ``b``, imported lazily from
``pipeline.pointmaps.<b>``, whose ``load_estimator(params: PointMapParams)`` builds it.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import NamedTuple, Protocol

import cv2
import numpy as np

from pipeline.config import PointMapParams
from schemas.errors import EndoCausalError
from schemas.records import Intrinsics
from schemas.vocab import PointMapFrame

MAP_SIZE = 112
SCALE_PERCENTILE = 95.0
_MIN_COVER = 0.5


class DepthView(NamedTuple):
    """One estimated view, at the frame's size."""

    depth: np.ndarray  # (H, W) float32 z-depth along the optical axis, in the estimator's units
    valid: np.ndarray  # (H, W) bool: where the depth is reliable


class DepthEstimator(Protocol):
    """A depth backend, with the provenance its point maps carry.

    ``estimate`` is handed at most ``batch_frames`` consecutive views of one recording at a
    time (so a multi-view model sees them together) and returns one view per frame.
    A backend that loads a model should cache it per process: the stage builds one
    estimator per episode. A backend may also offer ``point_maps(frames_rgb, intrinsics)
    -> list[PointMap]`` (e.g. maps in a multi-view world frame); :func:`view_point_maps`
    then uses it instead of :func:`point_map` of each estimated view.
    """

    name: str
    model_id: str
    checkpoint_sha256: str | None
    batch_frames: int
    coordinate_frame: PointMapFrame  # of the XYZ its maps carry

    def estimate(self, frames_rgb: Sequence[np.ndarray], intrinsics: Intrinsics) -> list[DepthView]:
        """One :class:`DepthView` per RGB uint8 (H, W, 3) frame."""
        ...


class EstimatorUnavailable(EndoCausalError, RuntimeError):
    """``pointmaps.backend`` names a backend this checkout does not have."""


class PointMap(NamedTuple):
    """One stored view and the scale its XYZ were divided by (None: no valid point)."""

    values: np.ndarray  # (4, size, size) float16: X, Y, Z, M
    scale: float | None

    @property
    def valid_fraction(self) -> float:
        return float(np.mean(self.values[3] > 0))


def load_estimator(params: PointMapParams) -> DepthEstimator:
    """The estimator ``params.backend`` names."""
    if params.backend == "photometric":
        from pipeline.pointmaps.photometric import PhotometricEstimator

        return PhotometricEstimator(params.photometric)
    module_name = f"{__name__}.{params.backend}"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        raise EstimatorUnavailable(
            f"pointmaps.backend {params.backend!r}: {module_name} is not part of this checkout "
            "(set pointmaps.backend: photometric for the embedded estimator)"
        ) from exc
    return module.load_estimator(params)


def resized_intrinsics(intrinsics: Intrinsics, width: int, height: int, size: int = MAP_SIZE) -> Intrinsics:
    """The intrinsics of a ``width`` x ``height`` image resized to ``size`` x ``size``.

    Pixel centres map as u' + 0.5 = (u + 0.5) * size / width (and likewise for v).
    """
    sx, sy = size / width, size / height
    return Intrinsics(
        fx=intrinsics.fx * sx,
        fy=intrinsics.fy * sy,
        cx=(intrinsics.cx + 0.5) * sx - 0.5,
        cy=(intrinsics.cy + 0.5) * sy - 0.5,
    )


def point_map(depth: np.ndarray, valid: np.ndarray, intrinsics: Intrinsics, size: int = MAP_SIZE) -> PointMap:
    """The [X, Y, Z, M] map of one view, ``size`` x ``size``, float16.

    Every valid pixel with positive finite depth is unprojected at full resolution with the
    recording's intrinsics (X = (u - cx) Z / fx, Y = (v - cy) Z / fy); the image is then
    resized by area averaging (``cv2.INTER_AREA``) of the valid points only: a map cell is
    valid (M = 1) when valid pixels cover at least half of it, and holds their mean XYZ (an
    image smaller than the map is interpolated bilinearly, the same way for points and cover).
    XYZ are thus camera-frame points, and a cell sees the ray of :func:`resized_intrinsics`.
    XYZ are divided by the 95th percentile of Z over the valid cells; invalid cells are 0,
    and a view without any valid cell is all zeros with scale None.
    """
    h, w = depth.shape
    keep = valid & np.isfinite(depth) & (depth > 0)
    z = np.where(keep, depth, 0).astype(np.float32)
    rays_x = ((np.arange(w, dtype=np.float32) - intrinsics.cx) / intrinsics.fx)[None, :]
    rays_y = ((np.arange(h, dtype=np.float32) - intrinsics.cy) / intrinsics.fy)[:, None]
    stack = np.dstack([z * rays_x, z * rays_y, z, keep.astype(np.float32)])
    small = cv2.resize(stack, (size, size), interpolation=cv2.INTER_AREA)
    cover = small[..., 3]
    mask = cover >= _MIN_COVER
    values = np.zeros((4, size, size), np.float16)
    if not mask.any():
        return PointMap(values, None)
    xyz = small[..., :3] / np.maximum(cover, _MIN_COVER)[..., None]
    scale = float(np.percentile(xyz[..., 2][mask], SCALE_PERCENTILE))
    values[:3] = np.where(mask, np.moveaxis(xyz, -1, 0) / scale, 0)
    values[3] = mask
    return PointMap(values, scale)


def view_point_maps(
    estimator: DepthEstimator, frames_rgb: Sequence[np.ndarray], intrinsics: Intrinsics
) -> list[PointMap]:
    """The point maps of frames: the estimator's own ``point_maps`` when it has one, else
    :func:`point_map` of each view it estimates."""
    own = getattr(estimator, "point_maps", None)
    if own is not None:
        return own(frames_rgb, intrinsics)
    return [point_map(v.depth, v.valid, intrinsics) for v in estimator.estimate(frames_rgb, intrinsics)]
