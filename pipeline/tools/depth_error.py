"""``endocausal pointmaps error``: each depth backend against ground-truth depth.

Per frame, over the pixels where both the estimate and the ground truth are valid:

* ``si_log``: the scale-invariant log error of Eigen et al. (2014),
  sqrt(mean(d^2) - mean(d)^2) with d = log(pred) - log(truth); 0 for any scaled copy;
* ``abs_rel``: mean |s pred - truth| / truth after median scaling, s = median(truth) / median(pred);
* ``spearman``: the rank correlation of pred and truth (ties averaged);
* ``valid``: the fraction of ground-truth pixels the estimator keeps.

Figures are means over frames, per dataset. Ground truth comes from

* the simulator: ``GROUNDTRUTH/<recording_id>/depth.npz`` (z-depth in 1/100 mm, 0 = none)
  for ``frames`` evenly spaced frames of each recording, with its video and intrinsics
  from ``RAW/<recording_id>/``; the depth is read frame by frame from the archive;
* the real frames of ``DEPTH_MANIFEST.csv`` (encodings in the folder's SOURCES.md):
  SimCol3D depth PNGs are 16-bit, mm = v / 65280 * 200, planar z; EndoSLAM's UnityCam
  PNGs hold an 8-bit code, larger = nearer and not metric, so only ``spearman`` (against
  the negated code) is defined there.

Every backend ``pointmaps.backend`` can name is tried; one whose loader raises a
:class:`~pipeline.pointmaps.EstimatorUnavailable` (no such module, or the backend's own
subclass of it, e.g. no checkpoint) is listed as not available, with the reason.
"""

from __future__ import annotations

import csv
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

import cv2
import numpy as np

from pipeline.config import PointMapParams
from pipeline.core.raw_layout import METADATA, VIDEO
from pipeline.core.video import iter_video_frames
from pipeline.pointmaps import DepthEstimator, EstimatorUnavailable, load_estimator
from schemas.records import Intrinsics, RecordingMetadata

SIMULATOR = "simulator"
DEPTH_ARCHIVE, DEPTH_KEY = "depth.npz", "depth_mm_x100"
MIN_PIXELS = 100  # a frame with fewer jointly valid pixels is left out
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


@dataclass(frozen=True)
class FrameError:
    """One frame's figures; si_log and abs_rel are None against ordinal ground truth."""

    si_log: float | None
    abs_rel: float | None
    spearman: float
    valid: float


@dataclass(frozen=True)
class DepthFrames:
    """Frames of one recording or sequence with their ground truth (pixels <= 0: none)."""

    dataset: str
    intrinsics: Intrinsics
    frames_rgb: list[np.ndarray]
    truths: list[np.ndarray]
    ordinal: bool = False  # truth is a nearness code: larger is nearer, not metric


@dataclass(frozen=True)
class RealSource:
    """How to read one real dataset of DEPTH_MANIFEST.csv (SOURCES.md)."""

    intrinsics: Intrinsics
    decode: Callable[[np.ndarray], np.ndarray]  # the depth PNG's array -> truth
    ordinal: bool


def _simcol_mm(png: np.ndarray) -> np.ndarray:
    return png.astype(np.float32) / 65280 * 200


def _endoslam_code(png: np.ndarray) -> np.ndarray:
    return (png[..., 0] if png.ndim == 3 else png).astype(np.float32)


REAL_SOURCES: dict[str, RealSource] = {
    # cam.txt says cx = 227.6; SOURCES.md's reprojection test puts the principal point at the centre.
    "simcol3d": RealSource(Intrinsics(fx=227.60416, fy=227.60416, cx=237.5, cy=237.5), _simcol_mm, ordinal=False),
    "endoslam-unity-stomach": RealSource(
        Intrinsics(fx=156.0418, fy=155.7529, cx=178.5604, cy=181.8043), _endoslam_code, ordinal=True
    ),
}


def scale_invariant_log_error(pred: np.ndarray, truth: np.ndarray) -> float:
    """Eigen et al. (2014): sqrt(mean(d^2) - mean(d)^2), d = log pred - log truth (positive arrays)."""
    d = np.log(pred.astype(np.float64)) - np.log(truth.astype(np.float64))
    return float(np.sqrt(max(np.mean(d * d) - np.mean(d) ** 2, 0.0)))


def median_scaled_abs_rel(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean |s pred - truth| / truth with s = median(truth) / median(pred)."""
    pred, truth = pred.astype(np.float64), truth.astype(np.float64)
    scaled = pred * (np.median(truth) / np.median(pred))
    return float(np.mean(np.abs(scaled - truth) / truth))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation, ties given their mean rank; 0 when either is constant."""
    ra, rb = _ranks(a), _ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def _ranks(values: np.ndarray) -> np.ndarray:
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)
    return ((ends - counts + ends - 1) / 2)[inverse]


def frame_error(pred: np.ndarray, valid: np.ndarray, truth: np.ndarray, ordinal: bool = False) -> FrameError | None:
    """The figures of one estimated frame; None with fewer than MIN_PIXELS jointly valid pixels."""
    has_truth = truth > 0
    both = valid & has_truth & np.isfinite(pred) & (pred > 0)
    if both.sum() < MIN_PIXELS:
        return None
    p, t = pred[both], truth[both]
    kept = float(both.sum() / has_truth.sum())
    if ordinal:
        return FrameError(None, None, spearman(p, -t), kept)
    return FrameError(scale_invariant_log_error(p, t), median_scaled_abs_rel(p, t), spearman(p, t), kept)


@dataclass(frozen=True)
class DatasetError:
    """Means over a dataset's frames; ``skipped`` frames had too few valid pixels."""

    frames: int
    skipped: int
    si_log: float | None
    abs_rel: float | None
    spearman: float | None
    valid: float | None


def summarise(errors: Sequence[FrameError | None]) -> DatasetError:
    kept = [e for e in errors if e is not None]

    def mean(values: list[float | None]) -> float | None:
        present = [v for v in values if v is not None]
        return float(np.mean(present)) if present else None

    return DatasetError(
        frames=len(kept),
        skipped=len(errors) - len(kept),
        si_log=mean([e.si_log for e in kept]),
        abs_rel=mean([e.abs_rel for e in kept]),
        spearman=mean([e.spearman for e in kept]),
        valid=mean([e.valid for e in kept]),
    )


def evaluate(estimator: DepthEstimator, sequences: Iterable[DepthFrames]) -> dict[str, DatasetError]:
    """Per dataset, in order of first appearance: the estimator's figures over its frames."""
    errors: dict[str, list[FrameError | None]] = {}
    for seq in sequences:
        found = errors.setdefault(seq.dataset, [])
        step = estimator.batch_frames
        for start in range(0, len(seq.frames_rgb), step):
            views = estimator.estimate(seq.frames_rgb[start : start + step], seq.intrinsics)
            for view, truth in zip(views, seq.truths[start : start + step], strict=True):
                found.append(frame_error(view.depth, view.valid, truth, seq.ordinal))
    return {dataset: summarise(found) for dataset, found in errors.items()}


def read_depth_frames(path: Path, frames: Sequence[int]) -> Iterator[np.ndarray]:
    """Frames (increasing) of a simulator depth archive as mm, one at a time, never the whole array."""
    with zipfile.ZipFile(path) as archive, archive.open(f"{DEPTH_KEY}.npy") as handle:
        version = np.lib.format.read_magic(handle)
        if version not in _HEADER_READERS:
            raise ValueError(f"{path}: unsupported .npy format version {version}")
        shape, fortran, dtype = _HEADER_READERS[version](handle)
        if fortran or len(shape) != 3:
            raise ValueError(f"{path}: expected a C-ordered (T, H, W) array, got {shape}")
        size = shape[1] * shape[2] * dtype.itemsize
        position = 0
        for frame in frames:
            if not position <= frame < shape[0]:
                raise ValueError(f"{path}: frame {frame} out of order or past {shape[0]} frames")
            handle.seek((frame - position) * size, 1)
            data = handle.read(size)
            position = frame + 1
            yield np.frombuffer(data, dtype).reshape(shape[1:]).astype(np.float32) / 100


def sample_frames(frame_count: int, frames: int) -> list[int]:
    """``frames`` evenly spaced frame indices over a recording (all of them if it is shorter)."""
    return sorted({round(float(x)) for x in np.linspace(0, frame_count - 1, min(frames, frame_count))})


def simulator_sequences(groundtruth: Path, raw_root: Path, frames: int) -> Iterator[DepthFrames]:
    """Each simulated recording's sampled frames with their ground-truth depth."""
    for directory in sorted(p for p in Path(groundtruth).iterdir() if (p / DEPTH_ARCHIVE).is_file()):
        raw = Path(raw_root) / directory.name
        metadata = RecordingMetadata.model_validate_json((raw / METADATA).read_text())
        wanted = sample_frames(metadata.frame_count, frames)
        picked = dict.fromkeys(wanted)
        for index, rgb in enumerate(iter_video_frames(raw / VIDEO)):
            if index in picked:
                picked[index] = rgb
            if index >= wanted[-1]:
                break
        kept = [f for f in wanted if picked[f] is not None]
        truths = list(read_depth_frames(directory / DEPTH_ARCHIVE, kept))
        yield DepthFrames(SIMULATOR, metadata.intrinsics, [picked[f] for f in kept], truths)


def real_sequences(realdata: Path, frames_per_dataset: int | None = None) -> Iterator[DepthFrames]:
    """The frames of DEPTH_MANIFEST.csv, one sequence per dataset (the first ``frames_per_dataset``)."""
    with open(Path(realdata) / "DEPTH_MANIFEST.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["source"] in REAL_SOURCES]
    for name, source in REAL_SOURCES.items():
        chosen = sorted((r for r in rows if r["source"] == name), key=lambda r: int(r["frame"]))[:frames_per_dataset]
        if not chosen:
            continue
        frames_rgb = [_read_rgb(Path(realdata) / r["rgb"]) for r in chosen]
        truths = [source.decode(_read_png(Path(realdata) / r["depth"])) for r in chosen]
        yield DepthFrames(name, source.intrinsics, frames_rgb, truths, source.ordinal)


def _read_png(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise ValueError(f"{path}: cannot read the image")
    return image


def _read_rgb(path: Path) -> np.ndarray:
    """8-bit RGB; SimCol3D's frames are 16-bit RGBA PNGs, which IMREAD_COLOR scales to 8 bits."""
    return cv2.cvtColor(_read_png(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def backend_errors(
    params: PointMapParams, sequences: Callable[[], Iterable[DepthFrames]]
) -> dict[str, dict[str, DatasetError] | str]:
    """Per backend: its figures per dataset, or why it is not available."""
    results: dict[str, dict[str, DatasetError] | str] = {}
    for backend in get_args(PointMapParams.model_fields["backend"].annotation):
        try:
            estimator = load_estimator(params.model_copy(update={"backend": backend}))
        except EstimatorUnavailable as exc:  # no such backend, or its checkpoint or environment is missing
            results[backend] = str(exc)
            continue
        results[backend] = evaluate(estimator, sequences())
    return results


def format_errors(results: dict[str, dict[str, DatasetError] | str]) -> str:
    """A plain-text table: one line per backend and dataset."""

    def figure(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.3f}"

    header = f"{'backend':<12} {'dataset':<24} {'frames':>6} {'si_log':>7} {'abs_rel':>7} {'spearman':>8} {'valid':>6}"
    lines = [header]
    for backend, found in results.items():
        if isinstance(found, str):
            lines.append(f"{backend:<12} not available: {found}")
            continue
        for dataset, e in found.items():
            skipped = f"  ({e.skipped} frames without valid pixels)" if e.skipped else ""
            lines.append(
                f"{backend:<12} {dataset:<24} {e.frames:>6} {figure(e.si_log):>7} {figure(e.abs_rel):>7} "
                f"{figure(e.spearman):>8} {figure(e.valid):>6}{skipped}"
            )
    return "\n".join(lines)
