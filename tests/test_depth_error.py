"""Depth error of the point-map backends: the metrics, the readers, the real frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pipeline.tools.depth_error as depth_error
from pipeline.config import PointMapParams
from pipeline.pointmaps import EstimatorUnavailable, load_estimator
from pipeline.tools.depth_error import (
    backend_errors,
    evaluate,
    format_errors,
    frame_error,
    median_scaled_abs_rel,
    read_depth_frames,
    real_sequences,
    sample_frames,
    scale_invariant_log_error,
    spearman,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
needs_realdata = pytest.mark.skipif(
    not (REALDATA / "DEPTH_MANIFEST.csv").is_file(), reason=f"real depth frames not found at {REALDATA}"
)


def _truth(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(5, 120, (40, 50)).astype(np.float32)


def test_a_scaled_copy_of_the_truth_has_no_error():
    truth = _truth()
    figures = frame_error(3.7 * truth, np.ones(truth.shape, bool), truth)
    assert figures.si_log == pytest.approx(0, abs=1e-6) and figures.abs_rel == pytest.approx(0, abs=1e-6)
    assert figures.spearman == pytest.approx(1) and figures.valid == 1.0


def test_si_log_is_the_spread_of_the_log_ratio():
    truth = _truth()
    sign = np.where(np.arange(truth.size).reshape(truth.shape) % 2 == 0, 1.0, -1.0)
    assert scale_invariant_log_error(2 * truth * np.exp(0.1 * sign), truth) == pytest.approx(0.1)
    assert median_scaled_abs_rel(np.array([1.0, 2.0, 4.0]), np.array([1.0, 2.0, 2.0])) == pytest.approx(1 / 3)


def test_spearman_averages_tied_ranks():
    assert spearman(np.array([1.0, 2.0, 2.0, 3.0]), np.array([10.0, 20.0, 20.0, 30.0])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == pytest.approx(-1.0)
    assert spearman(np.array([1.0, 1.0]), np.array([1.0, 2.0])) == 0.0


def test_frame_error_counts_only_jointly_valid_pixels_and_ordinal_truth_has_ranks_only():
    truth = _truth()
    truth[:, :10] = 0  # no ground truth there
    valid = np.ones(truth.shape, bool)
    valid[:20] = False
    pred = 2 * truth
    pred[:20] = 1e6  # invalid estimates are ignored
    figures = frame_error(pred, valid, truth)
    assert figures.si_log == pytest.approx(0, abs=1e-6) and figures.valid == pytest.approx(0.5)
    nearness = 200 - truth  # larger is nearer
    ordinal = frame_error(2 * truth, np.ones(truth.shape, bool), np.where(truth > 0, nearness, 0), ordinal=True)
    assert ordinal.si_log is None and ordinal.abs_rel is None and ordinal.spearman == pytest.approx(1.0)
    assert frame_error(pred, np.zeros(truth.shape, bool), truth) is None


def test_depth_archive_is_read_frame_by_frame(tmp_path):
    depth = np.random.default_rng(1).integers(0, 60000, (7, 6, 5), dtype=np.uint16)
    np.savez_compressed(tmp_path / "depth.npz", depth_mm_x100=depth)
    frames = list(read_depth_frames(tmp_path / "depth.npz", [1, 4, 6]))
    assert all(np.array_equal(f, depth[i] / np.float32(100)) for f, i in zip(frames, [1, 4, 6]))
    with pytest.raises(ValueError, match="out of order"):
        list(read_depth_frames(tmp_path / "depth.npz", [3, 2]))
    assert sample_frames(100, 5) == [0, 25, 50, 74, 99] and sample_frames(3, 8) == [0, 1, 2]


def test_unavailable_backends_are_listed_with_their_reason(monkeypatch):
    def load(params):
        if params.backend != "photometric":
            raise EstimatorUnavailable(f"no {params.backend} here")
        return load_estimator(params)

    monkeypatch.setattr(depth_error, "load_estimator", load)
    truth = _truth()
    rgb = np.full((*truth.shape, 3), 120, np.uint8)
    frames = depth_error.DepthFrames("flat", depth_error.REAL_SOURCES["simcol3d"].intrinsics, [rgb], [truth])
    results = backend_errors(PointMapParams(), lambda: [frames])
    assert results["da3"] == "no da3 here" and results["photometric"]["flat"].frames == 1
    table = format_errors(results)
    assert "da3          not available: no da3 here" in table and "photometric  flat" in table


@needs_realdata
def test_photometric_runs_on_real_frames_of_both_datasets():
    sequences = list(real_sequences(REALDATA, frames_per_dataset=1))
    assert [(s.dataset, len(s.frames_rgb), s.ordinal) for s in sequences] == [
        ("simcol3d", 1, False),
        ("endoslam-unity-stomach", 1, True),
    ]
    assert sequences[0].frames_rgb[0].dtype == np.uint8 and sequences[0].truths[0].max() <= 200
    results = evaluate(load_estimator(PointMapParams()), sequences)
    simcol, endoslam = results["simcol3d"], results["endoslam-unity-stomach"]
    assert simcol.frames == 1 and 0 < simcol.si_log < 0.5 and simcol.spearman > 0.5
    assert endoslam.frames == 1 and endoslam.si_log is None and endoslam.spearman > 0.5
