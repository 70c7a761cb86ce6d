"""Mask encodings shared by every exchange format: COCO RLE, CVAT RLE, polygons."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from pycocotools import mask as coco_mask
from shapely import make_valid
from shapely.geometry import Polygon

MIN_POLYGON_PX = 20  # regions smaller than this are not outlined
POLYGON_EPSILON_PX = 0.8  # Douglas-Peucker tolerance of outlines


@dataclass(frozen=True)
class CocoRle:
    """COCO compressed RLE (column-major), as pycocotools writes it."""

    counts: str
    height: int
    width: int

    def as_dict(self) -> dict:
        return {"size": [self.height, self.width], "counts": self.counts}


def encode_coco_rle(mask: np.ndarray) -> CocoRle:
    rle = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
    return CocoRle(rle["counts"].decode("ascii"), int(rle["size"][0]), int(rle["size"][1]))


def decode_coco_rle(rle: CocoRle) -> np.ndarray:
    """Boolean (H, W) mask of a COCO RLE (compressed string or uncompressed list counts)."""
    counts = rle.counts
    obj = {"size": [rle.height, rle.width], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    if not isinstance(counts, str):
        obj = coco_mask.frPyObjects(obj, rle.height, rle.width)
    return coco_mask.decode(obj).astype(bool)


def mask_bbox(mask: np.ndarray) -> list[float]:
    """[x, y, w, h] of a non-empty mask, in pixels (COCO convention)."""
    ys, xs = np.nonzero(mask)
    return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1)]


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def mask_polygon(mask: np.ndarray) -> np.ndarray | None:
    """Outline (k, 2) of the largest connected region of a mask, or None if too small.

    In continuous image coordinates, as CVAT, COCO and the image centre (W/2, H/2) use them:
    pixel (column i, row j) covers [i, i+1] x [j, j+1], so the outline runs through the boundary
    pixels' centres (i + 0.5, j + 0.5)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    largest = max(contours, key=cv2.contourArea)
    if cv2.contourArea(largest) < MIN_POLYGON_PX:
        return None
    poly = cv2.approxPolyDP(largest, POLYGON_EPSILON_PX, True).reshape(-1, 2).astype(float)
    if len(poly) < 3:
        return None
    outline = Polygon(poly)
    if outline.is_valid:
        return poly + 0.5
    # Simplification can fold a thin region onto itself: keep its largest valid part.
    parts = [g for g in getattr(make_valid(outline), "geoms", [make_valid(outline)]) if isinstance(g, Polygon)]
    parts = [g for g in parts if g.area >= 1.0]
    return np.asarray(max(parts, key=lambda g: g.area).exterior.coords)[:-1] + 0.5 if parts else None


def polygon_mask(points: np.ndarray, height: int, width: int) -> np.ndarray:
    """Boolean (H, W) raster of a polygon in continuous image coordinates (pixel (i, j) covers
    [i, i+1] x [j, j+1]): the pixels whose centres it covers, its outline included."""
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [np.floor(np.asarray(points, float)).astype(np.int32)], 1)
    return mask.astype(bool)


def encode_cvat_rle(mask: np.ndarray) -> tuple[str, int, int, int, int]:
    """CVAT's mask RLE: runs over the mask's box, row-major, starting with a zero run.

    Returns (rle, left, top, width, height) as CVAT's ``<mask>`` element stores them.
    """
    ys, xs = np.nonzero(mask)
    left, top = int(xs.min()), int(ys.min())
    box = mask[top : ys.max() + 1, left : xs.max() + 1].ravel().astype(np.int8)
    change = np.flatnonzero(np.diff(box)) + 1
    bounds = np.concatenate([[0], change, [box.size]])
    runs = np.diff(bounds).tolist()
    if box[0] == 1:
        runs.insert(0, 0)
    height, width = mask[top : ys.max() + 1, left : xs.max() + 1].shape
    return ", ".join(map(str, runs)), left, top, width, height


def decode_cvat_rle(
    rle: str, left: int, top: int, width: int, height: int, image_height: int, image_width: int
) -> np.ndarray:
    """Boolean (H, W) image mask of a CVAT ``<mask>`` element."""
    runs = np.array([int(v) for v in rle.replace(" ", "").split(",") if v != ""], dtype=np.int64)
    if runs.sum() != width * height:
        raise ValueError(f"RLE covers {runs.sum()} pixels, the box {width}x{height} has {width * height}")
    values = np.arange(len(runs)) % 2
    box = np.repeat(values, runs).astype(bool).reshape(height, width)
    mask = np.zeros((image_height, image_width), bool)
    mask[top : top + height, left : left + width] = box[: image_height - top, : image_width - left]
    return mask
