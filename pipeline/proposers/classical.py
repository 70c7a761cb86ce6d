"""The embedded classical proposer: illumination and colour cues, tracked across frames.

Each frame is resized to ``work_width`` and analysed there; masks are scaled back to the
frame. All levels and sizes come from ``ClassicalParams``.

Lumen and stenosis. The endoscope carries its light, so brightness falls with distance
and the far lumen is the darkest region. With ``m`` the frame's mean blurred luminance:

* the *far region* is the connected region around the darkest pixel below
  ``lumen_level * m``, closed (``lumen_close_px``) and hole-filled, so that a lit
  narrowing face deep in the dark tube belongs to it; there is none when even the darkest
  pixel is brighter (haze, or the tip against the wall);
* a far region smaller than ``lumen_min_area`` of the frame is a narrowed opening (the far
  part of an open lumen subtends a roughly fixed angle): stenosis, no lumen;
* otherwise the *core*, the region around the darkest pixel below ``stenosis_level * m``,
  is an opening inside the lumen when it is compact (solidity >= stenosis_min_solidity)
  and the far region covers at least ``lumen_ring_ratio`` times its area: stenosis = core,
  lumen = far region less the core; else the far region is the lumen;
* an opening stands only if its rim (a band ``stenosis_rim_px`` wide) is at least
  ``stenosis_rim_contrast`` times brighter than it, as a narrowing's face is lit around
  its hole; otherwise the far region is the lumen.

Polyps and ulcers. Shading multiplies all channels alike, so the log chroma
``log(R/G)`` and ``log(G/B)`` is compared with its local background (a normalised
Gaussian average over pixels bright enough to carry colour, taken again without the
outliers). Polyps are compact regions redder than their surround by ``polyp_redness``
(opened to drop thin vessels, hole-filled over their specular highlights) that hold
pixels redder by ``polyp_core_redness``. Ulcers are compact regions paler (less red by
``ulcer_pallor``) and yellower (``ulcer_yellowness``, which rejects white highlights) than
their surround, whose rim's redness over the background reaches ``ulcer_rim_redness``.

Scores are cue strength over its detection threshold, halved and clipped: 0.5 at the
threshold, 1 at twice it. Detections continue the track of their class that they overlap
most (IoU >= track_min_iou) or whose centroid is nearest (within track_max_jump image
diagonals), matched greedily and deterministically; a track unseen for more than
``track_max_gap`` frames ends, and new tracks take the next id.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from annotator.masks import mask_iou
from pipeline.config import ClassicalParams
from pipeline.proposers.base import MaskProposal
from schemas.vocab import InstanceClass, ProposerBackend

MODEL_ID = "endocausal-classical-1"


@dataclass(frozen=True)
class Detection:
    """One instance found on one frame (mask at the resolution it was found at)."""

    instance_class: InstanceClass
    mask: np.ndarray  # bool (h, w)
    score: float


@dataclass(frozen=True)
class FrameCues:
    """Per-pixel cues of one working-resolution frame."""

    luma: np.ndarray  # float32 (h, w), blurred luminance in [0, 1]
    redness: np.ndarray  # log(R/G) minus its local background
    yellowness: np.ndarray  # log(G/B) minus its local background
    coloured: np.ndarray  # bool: bright enough to carry colour


def _strength(cue: float, threshold: float) -> float:
    return float(min(1.0, max(0.0, 0.5 * cue / threshold)))


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    flood = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), np.uint8)
    flood[1:-1, 1:-1] = mask
    cv2.floodFill(flood, None, (0, 0), 1)
    return mask | (flood[1:-1, 1:-1] == 0)


def _component_at(mask: np.ndarray, index: int) -> np.ndarray:
    """The 8-connected component of ``mask`` holding flat pixel ``index`` (empty if unset)."""
    if not mask.flat[index]:
        return np.zeros_like(mask)
    _, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    return labels == labels.flat[index]


def _disc(size: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _solidity(mask: np.ndarray) -> float:
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.contourArea(cv2.convexHull(np.concatenate(contours)))
    return float(np.count_nonzero(mask) / max(hull, 1.0))


def _local_mean(image: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian average of ``image`` over pixels with ``weight``, computed at a coarser scale."""
    h, w = image.shape
    step = max(1, int(sigma // 2))
    size = (max(1, w // step), max(1, h // step))
    num = cv2.GaussianBlur(cv2.resize(image * weight, size, interpolation=cv2.INTER_AREA), (0, 0), sigma / step)
    den = cv2.GaussianBlur(cv2.resize(weight, size, interpolation=cv2.INTER_AREA), (0, 0), sigma / step)
    return cv2.resize(num / np.maximum(den, 1e-3), (w, h), interpolation=cv2.INTER_LINEAR)


def frame_cues(rgb: np.ndarray, params: ClassicalParams) -> FrameCues:
    """Luminance and background-relative chroma of a working-resolution RGB frame.

    The background is averaged twice: the second time without the pixels whose redness
    strays from the first by more than ``background_outlier`` (the lesions themselves).
    """
    luma = cv2.GaussianBlur(
        cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255, (0, 0), params.luma_sigma_px
    )
    log = np.log(cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), params.chroma_sigma_px) + params.chroma_floor)
    rg, gb = log[..., 0] - log[..., 1], log[..., 1] - log[..., 2]
    coloured = luma >= params.valid_luma
    weight = coloured.astype(np.float32)
    typical = np.abs(rg - _local_mean(rg, weight, params.background_sigma_px)) <= params.background_outlier
    weight *= typical
    return FrameCues(
        luma,
        rg - _local_mean(rg, weight, params.background_sigma_px),
        gb - _local_mean(gb, weight, params.background_sigma_px),
        coloured,
    )


def _rim_contrast(opening: np.ndarray, luma: np.ndarray, params: ClassicalParams) -> float:
    """Mean luma of the band around ``opening`` over the opening's own."""
    rim = cv2.dilate(opening.view(np.uint8), _disc(2 * params.stenosis_rim_px + 1)).view(bool) & ~opening
    return float(luma[rim].mean() / max(float(luma[opening].mean()), 1e-3)) if rim.any() else 0.0


def _dark_region(luma: np.ndarray, level: float, seed: int, params: ClassicalParams) -> np.ndarray:
    dark = (luma < level).view(np.uint8)
    closed = cv2.morphologyEx(dark, cv2.MORPH_CLOSE, _disc(params.lumen_close_px)).view(bool)
    return _component_at(_fill_holes(closed), seed)


def _opening(luma: np.ndarray, far: np.ndarray, mean: float, seed: int, params: ClassicalParams) -> np.ndarray | None:
    """The stenosis opening candidate: the whole far region when it is too small to be an
    open lumen, else a compact dark core well inside it, or None."""
    if np.count_nonzero(far) < params.lumen_min_area * far.size:
        return far
    core = _component_at(luma < params.stenosis_level * mean, seed)
    area = np.count_nonzero(core)
    if (
        area
        and np.count_nonzero(far) >= params.lumen_ring_ratio * area
        and _solidity(core) >= params.stenosis_min_solidity
    ):
        return core
    return None


def detect_openings(cues: FrameCues, params: ClassicalParams) -> list[Detection]:
    """Lumen and stenosis opening of one frame (decision rule in the module doc)."""
    luma = cues.luma
    mean = float(luma.mean())
    seed = int(np.argmin(luma))
    far = _dark_region(luma, params.lumen_level * mean, seed, params)
    if not far.any():
        return []
    found = []
    opening = _opening(luma, far, mean, seed, params)
    rim = _rim_contrast(opening, luma, params) if opening is not None else 0.0
    if rim >= params.stenosis_rim_contrast:
        found.append(Detection(InstanceClass.STENOSIS, opening, _strength(rim, params.stenosis_rim_contrast)))
        lumen = far & ~opening
    else:
        lumen = far
    if lumen.any():
        darkness = 1 - float(luma[lumen].mean()) / mean
        found.append(Detection(InstanceClass.LUMEN, lumen, _strength(darkness, 1 - params.lumen_level)))
    return found


def _compact_components(
    candidate: np.ndarray, cue: np.ndarray, threshold: float, min_area: float, max_area: float, min_solidity: float
) -> list[tuple[np.ndarray, float]]:
    """Hole-filled compact components of ``candidate`` in the area range, with their mean cue."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(candidate.view(np.uint8), connectivity=8)
    out = []
    for label in range(1, n):
        area = stats[label, cv2.CC_STAT_AREA]
        if not min_area * candidate.size <= area <= max_area * candidate.size:
            continue
        mask = _fill_holes(labels == label)
        if _solidity(mask) >= min_solidity:
            out.append((mask, _strength(float(cue[labels == label].mean()), threshold)))
    return out


def detect_polyps(cues: FrameCues, params: ClassicalParams) -> list[Detection]:
    """Compact regions redder than their surround that hold a strongly red core."""
    weak = ((cues.redness > params.polyp_redness) & cues.coloured).view(np.uint8)
    weak = cv2.morphologyEx(weak, cv2.MORPH_OPEN, _disc(params.polyp_open_px))
    _, labels = cv2.connectedComponents(weak, connectivity=8)
    cores = np.unique(labels[(cues.redness > params.polyp_core_redness) & (labels > 0)])
    red = np.isin(labels, cores) & (labels > 0)
    return [
        Detection(InstanceClass.POLYP, mask, score)
        for mask, score in _compact_components(
            red,
            cues.redness,
            params.polyp_redness,
            params.polyp_min_area,
            params.polyp_max_area,
            params.polyp_min_solidity,
        )
    ]


def detect_ulcers(cues: FrameCues, params: ClassicalParams) -> list[Detection]:
    """Compact pale-yellow regions with a red rim."""
    pale = (cues.redness < -params.ulcer_pallor) & (cues.yellowness > params.ulcer_yellowness) & cues.coloured
    pale = cv2.morphologyEx(pale.view(np.uint8), cv2.MORPH_OPEN, _disc(params.ulcer_open_px)).view(bool)
    found = []
    for mask, score in _compact_components(
        pale,
        -cues.redness,
        params.ulcer_pallor,
        params.ulcer_min_area,
        params.ulcer_max_area,
        params.ulcer_min_solidity,
    ):
        rim = cv2.dilate(mask.view(np.uint8), _disc(2 * params.ulcer_rim_px + 1)).view(bool) & ~mask & cues.coloured
        rim_red = float(cues.redness[rim].mean()) if rim.any() else 0.0
        if rim_red >= params.ulcer_rim_redness:
            found.append(Detection(InstanceClass.ULCER, mask, score))
    return found


@dataclass
class _Track:
    track_id: int
    instance_class: InstanceClass
    mask: np.ndarray
    centroid: np.ndarray
    last_frame: int


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


class Tracker:
    """Stable track ids for per-frame detections (matching rule in the module doc)."""

    def __init__(self, params: ClassicalParams) -> None:
        self._params = params
        self._tracks: list[_Track] = []
        self._next_id = 0

    def assign(self, frame_index: int, detections: Sequence[Detection]) -> list[int]:
        """Track ids of one frame's detections, in their order; frames must come in order."""
        p = self._params
        self._tracks = [t for t in self._tracks if frame_index - t.last_frame <= p.track_max_gap + 1]
        centroids = [_centroid(d.mask) for d in detections]
        diagonal = float(np.hypot(*detections[0].mask.shape)) if detections else 1.0
        pairs = []
        for i, d in enumerate(detections):
            for j, t in enumerate(self._tracks):
                if t.instance_class is not d.instance_class:
                    continue
                iou = mask_iou(d.mask, t.mask)
                jump = float(np.hypot(*(centroids[i] - t.centroid))) / diagonal
                if iou >= p.track_min_iou or jump <= p.track_max_jump:
                    pairs.append((-iou, jump, i, j))
        ids: list[int | None] = [None] * len(detections)
        taken: set[int] = set()
        for _, _, i, j in sorted(pairs):
            if ids[i] is None and j not in taken:
                ids[i] = self._tracks[j].track_id
                taken.add(j)
                self._tracks[j].mask, self._tracks[j].centroid = detections[i].mask, centroids[i]
                self._tracks[j].last_frame = frame_index
        for i, d in enumerate(detections):
            if ids[i] is None:
                ids[i] = self._next_id
                self._tracks.append(_Track(self._next_id, d.instance_class, d.mask, centroids[i], frame_index))
                self._next_id += 1
        return [int(i) for i in ids]


class ClassicalProposer:
    """Lumen, stenosis, polyp and ulcer proposals from OpenCV cues (see the module doc)."""

    backend = ProposerBackend.CLASSICAL
    model_id = MODEL_ID
    checkpoint_sha256: str | None = None

    def __init__(self, params: ClassicalParams, prompts: tuple[InstanceClass, ...]) -> None:
        self.params = params
        self.prompts = tuple(prompts)

    def _work_size(self, height: int, width: int) -> tuple[int, int]:
        w = min(self.params.work_width, width)
        return w, max(1, round(height * w / width))

    def detect_work(self, rgb: np.ndarray) -> list[Detection]:
        """Detections of the prompted classes on one RGB frame, at working resolution."""
        size = self._work_size(*rgb.shape[:2])
        work = rgb if size == (rgb.shape[1], rgb.shape[0]) else cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        cues = frame_cues(work, self.params)
        found: list[Detection] = []
        if InstanceClass.STENOSIS in self.prompts or InstanceClass.LUMEN in self.prompts:
            found += [d for d in detect_openings(cues, self.params) if d.instance_class in self.prompts]
        if InstanceClass.POLYP in self.prompts:
            found += detect_polyps(cues, self.params)
        if InstanceClass.ULCER in self.prompts:
            found += detect_ulcers(cues, self.params)
        return found

    @staticmethod
    def full_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
        """A working-resolution mask scaled to the frame."""
        if mask.shape == (height, width):
            return mask
        return cv2.resize(mask.view(np.uint8) * np.uint8(255), (width, height), interpolation=cv2.INTER_LINEAR) > 127

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        """Detections of the prompted classes on one RGB frame, masks at the frame's size."""
        h, w = rgb.shape[:2]
        return [Detection(d.instance_class, self.full_mask(d.mask, h, w), d.score) for d in self.detect_work(rgb)]

    def propose(self, frames: Iterable[np.ndarray], n_frames: int) -> Iterator[MaskProposal]:
        """Tracked proposals for RGB uint8 frames, streamed in order (``n_frames`` is not needed)."""
        tracker = Tracker(self.params)
        for index, rgb in enumerate(frames):
            h, w = rgb.shape[:2]
            detections = self.detect_work(rgb)
            for d, track in zip(detections, tracker.assign(index, detections)):
                yield MaskProposal(index, track, d.instance_class, self.full_mask(d.mask, h, w), d.score)
