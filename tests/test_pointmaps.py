"""Point maps (SPEC §3.16): the photometric estimator, the [X, Y, Z, M] map, the stage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import Params, PhotometricParams, PointMapParams, load_params
from pipeline.core.video import iter_video_frames
from pipeline.pointmaps import (
    MAP_SIZE,
    DepthView,
    EstimatorUnavailable,
    PointMap,
    load_estimator,
    point_map,
    resized_intrinsics,
    view_point_maps,
)
from pipeline.pointmaps.photometric import MODEL_ID, photometric_depth, ray_geometry
from pipeline.stages.ingest import ingest
from pipeline.stages.pointmaps import pointmaps
from pipeline.stages.sample import write_sample
from pipeline.tools.depth_error import evaluate, scale_invariant_log_error, simulator_sequences
from schemas.pointmaps import PointMapIndex
from schemas.records import Decision, Intrinsics, RecordingMetadata
from schemas.tables import read_records, write_table

PHOTOMETRIC = PhotometricParams()
K = Intrinsics(fx=60.0, fy=60.0, cx=47.5, cy=39.5)  # 96 x 80
TISSUE = np.array([1.0, 0.75, 0.65], np.float32)  # linear RGB reflectance, reddish


def _plane_depth(width: int, height: int, intrinsics: Intrinsics, normal=(0.3, -0.2, 1.0), offset=30.0) -> np.ndarray:
    """Z of the plane normal . X = offset seen through each pixel."""
    x = (np.arange(width) - intrinsics.cx) / intrinsics.fx
    y = (np.arange(height) - intrinsics.cy) / intrinsics.fy
    n = np.asarray(normal)
    return (offset / (n[0] * x[None, :] + n[1] * y[:, None] + n[2])).astype(np.float32)


def _render_inverse_square(z: np.ndarray, intrinsics: Intrinsics, params: PhotometricParams) -> np.ndarray:
    """The prior's own world: light at the camera, 1 / r^2, constant albedo * cos, vignetting, gamma."""
    cos, sin2 = ray_geometry(z.shape[1], z.shape[0], intrinsics)
    r = z / cos
    linear = (1 - params.vignetting * sin2 / sin2.max()) / (r * r)
    linear = 0.8 * linear / linear.max()
    encoded = (linear[..., None] * TISSUE) ** (1 / params.gamma)
    return np.rint(encoded * 255).astype(np.uint8)


def test_photometric_depth_is_proportional_to_the_truth_under_its_prior():
    truth = _plane_depth(96, 80, K)
    rgb = _render_inverse_square(truth, K, PHOTOMETRIC)
    view = photometric_depth(rgb, K, PHOTOMETRIC)
    assert view.depth.shape == truth.shape and view.depth.dtype == np.float32
    assert view.valid.mean() > 0.95
    assert scale_invariant_log_error(view.depth[view.valid], truth[view.valid]) < 0.01
    flat = photometric_depth(rgb, K, PHOTOMETRIC.model_copy(update={"vignetting": 0.0}))
    assert scale_invariant_log_error(flat.depth, truth) > 0.02, "vignetting uncorrected: off-axis looks farther"


def test_mask_excludes_clipped_black_and_specular_pixels():
    rgb = np.full((80, 96, 3), 110, np.uint8)
    rgb[5:15, 5:15] = (255, 120, 100)  # red channel clipped
    rgb[5:15, 40:50] = 0  # black
    rgb[5:15, 70:80] = 8  # very dark
    rgb[50:53, 40:43] = 240  # a small white highlight on the mid-grey wall
    valid = photometric_depth(rgb, K, PHOTOMETRIC).valid
    assert not valid[5:15, 5:15].any() and not valid[5:15, 40:50].any() and not valid[5:15, 70:80].any()
    assert not valid[48:55, 40:43].any() and not valid[50:53, 38:45].any(), "the highlight, grown by 2 px"
    assert valid[30:40, 20:30].all() and valid[60:, 70:].all()
    assert not valid[16, 10] and valid[20, 10], "clipped pixels grow by mask_dilate_px = 2"


def test_point_map_of_a_fronto_parallel_plane_follows_the_intrinsics():
    intrinsics = Intrinsics(fx=100.0, fy=90.0, cx=111.5, cy=100.0)
    depth = np.full((224, 224), 5.0, np.float32)
    result = point_map(depth, np.ones_like(depth, bool), intrinsics)
    values = result.values
    assert values.shape == (4, MAP_SIZE, MAP_SIZE) and values.dtype == np.float16
    assert result.scale == pytest.approx(5.0) and result.valid_fraction == 1.0
    assert np.all(values[3] == 1) and np.allclose(values[2], 1.0)
    small = resized_intrinsics(intrinsics, 224, 224)
    assert (small.fx, small.cx) == (50.0, 55.5)
    for i, j in ((0, 0), (40, 90), (111, 7)):
        x, y, z = values[:3, i, j].astype(np.float64)
        assert x / z == pytest.approx((j - small.cx) / small.fx, abs=2e-3)
        assert y / z == pytest.approx((i - small.cy) / small.fy, abs=2e-3)


def test_point_map_scales_by_the_p95_of_valid_z_and_drops_invalid_points():
    depth = _plane_depth(96, 80, K)
    valid = np.ones_like(depth, bool)
    valid[:, :30] = False
    depth[5, 60] = np.nan  # a valid pixel without finite depth is dropped, not propagated
    depth[6, 60] = -1.0
    result = point_map(depth, valid, K)
    values = result.values.astype(np.float32)
    m = values[3]
    assert set(np.unique(m)) == {0.0, 1.0} and np.isfinite(values).all()
    assert np.all(values[:3, m == 0] == 0)
    assert np.percentile(values[2][m == 1], 95) == pytest.approx(1.0, abs=2e-3)
    assert result.scale == pytest.approx(np.percentile(depth[valid & (depth > 0)], 95), rel=0.02)
    assert 0.6 < result.valid_fraction < 0.75
    small = resized_intrinsics(K, 96, 80)
    x, _, z = values[:3, 56, 80]
    assert x / z == pytest.approx((80 - small.cx) / small.fx, abs=0.01)


def test_a_view_without_valid_points_is_zeros_without_scale():
    depth = np.ones((80, 96), np.float32)
    result = point_map(depth, np.zeros_like(depth, bool), K)
    assert result.scale is None and result.valid_fraction == 0.0
    assert not result.values.any() and np.isfinite(result.values).all()


def test_backends_load_lazily_with_their_provenance():
    estimator = load_estimator(PointMapParams())
    assert (estimator.name, estimator.model_id, estimator.checkpoint_sha256) == ("photometric", MODEL_ID, None)
    with pytest.raises(EstimatorUnavailable, match="pipeline.pointmaps.nosuch is not part of this checkout"):
        load_estimator(PointMapParams.model_construct(backend="nosuch"))


def test_an_estimators_own_point_maps_take_precedence():
    class WorldFrame:
        name, model_id, checkpoint_sha256, batch_frames = "fake", "fake-1", None, 2

        def estimate(self, frames_rgb, intrinsics):
            return [DepthView(np.ones((80, 96), np.float32), np.ones((80, 96), bool)) for _ in frames_rgb]

        def point_maps(self, frames_rgb, intrinsics):
            return [PointMap(np.full((4, MAP_SIZE, MAP_SIZE), 7, np.float16), 1.0) for _ in frames_rgb]

    frames = [np.zeros((80, 96, 3), np.uint8)] * 2
    assert all(m.values[0, 0, 0] == 7 for m in view_point_maps(WorldFrame(), frames, K))
    del WorldFrame.point_maps
    assert all(m.values[2, 0, 0] == 1 for m in view_point_maps(WorldFrame(), frames, K))


# --- the stage, on a tiny simulated sample -------------------------------------------------


def _decision(
    episode: str, recording: str, frame: int, on: bool, variant: str = "original", views: tuple[int, ...] = (), **extra
) -> Decision:
    """A decision whose geometry uses the maps of ``views`` (its geometry_frames)."""
    state = "ON" if on else "OFF"
    return Decision(
        episode_id=episode,
        recording_id=recording,
        variant=variant,
        step=frame // 4 + 1,
        frame_index=frame,
        is_transition=extra.get("is_transition", False),
        image_width=96,
        image_height=80,
        target_source="teleop",
        motion_action="forward",
        action_source="teleop",
        navigation_state="traverse_stenosis" if on else "explore_lumen",
        safety_constraint="none",
        reconstruction_action="no_change",
        reconstruction_state_prev=state,
        reconstruction_state=state,
        geometry_available=bool(views),
        geometry_frames=list(views),
        opening_shape="crescent" if views else "not observable",
        reasoning="test",
        lesion_present_polyp=False,
        lesion_present_ulcer=False,
        lesion_present_stenosis=False,
        write_polyp=False,
        write_ulcer=False,
        write_stenosis=False,
        needs_review=False,
        rule_version="test",
        params_hash="test",
        source_annotation_ids=[],
    )


A, B = "sim-000-esophagus", "sim-001-colon"


@pytest.fixture(scope="module")
def sample(tmp_path_factory) -> tuple[Path, Params]:
    """Two 96 x 80 simulated recordings, ingested, and a hand-written decisions table: A's
    decisions use the maps of frames 20 to 40 at stride 2 (a transition sample at 22 one of
    them), B never has geometry; an augmented variant of A, listing frames, must be ignored."""
    root = tmp_path_factory.mktemp("pointmaps")
    base = load_params("params.yaml")
    params = base.model_copy(
        update={"sample": base.sample.model_copy(update={"recordings": 2, "width": 96, "height": 80})}
    )
    write_sample(params, root / "raw", root / "ann", root / "gt")
    ingest(root / "raw", root / "ingest", params.ingest, params.executor)
    used = {24: (20,), 36: (20, 22, 24, 26, 28, 30), 44: tuple(range(20, 41, 2))}
    rows = [_decision(f"{A}-original", A, f, 20 <= f <= 40, views=used.get(f, ())) for f in range(0, 64, 4)]
    rows += [_decision(f"{A}-original", A, 22, True, views=(20,), is_transition=True)]
    rows += [_decision(f"{A}-aug-1", A, f, True, variant="aug-1", views=(0,) if f else ()) for f in range(0, 64, 4)]
    rows += [_decision(f"{B}-original", B, f, False) for f in range(0, 64, 4)]
    write_table(rows, Decision, root / "decisions.parquet")
    return root, params


def test_stage_writes_one_file_per_original_episode_and_an_index(sample):
    root, params = sample
    out = root / "pointmaps"
    args = ["pointmaps", "--decisions", str(root / "decisions.parquet"), "--ingest", str(root / "ingest")]
    done = CliRunner().invoke(app, [*args, "--raw", str(root / "raw"), "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert "11 views" in done.output
    assert sorted(p.name for p in out.iterdir()) == ["index.parquet", f"{A}-original.npy", f"{B}-original.npy"]
    maps = np.load(out / f"{A}-original.npy")
    assert maps.shape == (11, 4, MAP_SIZE, MAP_SIZE) and maps.dtype == np.float16
    assert np.load(out / f"{B}-original.npy").shape == (0, 4, MAP_SIZE, MAP_SIZE)
    index = read_records(out / "index.parquet", PointMapIndex)
    assert [r.frame_index for r in index] == list(range(20, 41, 2))
    assert [r.index_in_file for r in index] == list(range(11))
    assert {(r.file, r.estimator, r.model_id, r.checkpoint_sha256, r.coordinate_frame) for r in index} == {
        (f"{A}-original.npy", "photometric", MODEL_ID, None, "camera")
    }
    for row, view in zip(index, maps):
        m = view[3].astype(np.float32)
        assert set(np.unique(m)) <= {0.0, 1.0} and row.valid_fraction == pytest.approx(m.mean())
        assert np.percentile(view[2][m == 1].astype(np.float32), 95) == pytest.approx(1.0, abs=2e-3)

    meta = read_records(root / "ingest" / "recordings.parquet", RecordingMetadata, where={"recording_id": A})[0]
    frame = next(f for i, f in enumerate(iter_video_frames(root / "raw" / A / "video.mp4")) if i == 30)
    view = photometric_depth(frame, meta.intrinsics, params.pointmaps.photometric)
    direct = point_map(view.depth, view.valid, meta.intrinsics)
    assert np.array_equal(maps[5], direct.values) and index[5].scale == pytest.approx(direct.scale)

    serial = params.executor.model_copy(update={"workers": 1})
    again = pointmaps(
        root / "decisions.parquet", root / "ingest", root / "raw", root / "again", params.pointmaps, serial
    )
    assert again == 11
    assert all((root / "again" / p.name).read_bytes() == p.read_bytes() for p in out.iterdir())


def test_stage_fails_when_the_video_is_shorter_than_the_views(sample):
    root, params = sample
    meta = read_records(root / "ingest" / "recordings.parquet", RecordingMetadata, where={"recording_id": B})[0]
    last = meta.frame_count - 1
    rows = [_decision(f"{B}-original", B, last + 6, True, views=(last - 2, last, last + 2))]
    write_table(rows, Decision, root / "late.parquet")
    with pytest.raises(ValueError, match=f"ends before frame {last + 2}$"):
        pointmaps(
            root / "late.parquet", root / "ingest", root / "raw", root / "late", params.pointmaps, params.executor
        )
    assert not (root / "late").exists()


# Photometric backend on the 2-recording 96 x 80 sample, 8 frames each: measured si_log 0.180.
SIMULATOR_SI_LOG_CEILING = 0.23


def test_photometric_simulator_depth_error_stays_under_its_ceiling(sample):
    root, params = sample
    result = evaluate(load_estimator(params.pointmaps), simulator_sequences(root / "gt", root / "raw", 8))
    figures = result["simulator"]
    assert figures.frames >= 12 and figures.si_log < SIMULATOR_SI_LOG_CEILING, figures
    assert figures.spearman > 0.85


def test_error_command_prints_a_table(sample):
    root, _ = sample
    args = ["pointmaps", "error", "--groundtruth", str(root / "gt"), "--raw", str(root / "raw"), "--frames", "3"]
    done = CliRunner().invoke(app, [*args, "--no-real"])
    assert done.exit_code == 0, done.output
    lines = done.output.splitlines()
    assert "si_log" in lines[0] and any(line.startswith("photometric  simulator") for line in lines)
