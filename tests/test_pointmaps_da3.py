"""The da3 point-map backend: Depth Anything 3 in its own environment, driven from ours.

The slow tests build a tiny randomly-initialised DA3 (tests/tiny_da3.py) with ``.venv-da3``'s
Python and run :class:`Da3Estimator`'s worker on it, end to end; the others need no
environment.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline import pointmaps
from pipeline.config import Da3Params, PointMapParams
from pipeline.core.raw_layout import VIDEO
from pipeline.core.video import iter_video_frames
from pipeline.pointmaps import point_map
from pipeline.pointmaps.da3 import DA3_PYTHON, Da3Error, Da3Estimator, Da3Scene, confident, world_point_map
from schemas.atomic import sha256_tree
from schemas.records import Intrinsics

TESTS = Path(__file__).resolve().parent
SIDE = 112  # frames and process_res: DA3's processed resolution is the map's, so no resizing
PERCENTILE = 40.0
INTRINSICS = Intrinsics(fx=60.0, fy=60.0, cx=56.0, cy=56.0)

needs_env = pytest.mark.skipif(not DA3_PYTHON.is_file(), reason=f"{DA3_PYTHON} is missing: run `make da3-env`")


def test_missing_checkpoint_names_the_directory_and_the_params_key(tmp_path: Path) -> None:
    with pytest.raises(Da3Error, match=r"absent-da3 \(params key pointmaps\.da3\.checkpoint\)"):
        Da3Estimator(Da3Params(checkpoint=str(tmp_path / "absent-da3")))


def test_missing_environment_names_the_make_target(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(Da3Error, match=r"\.venv-da3/bin/python is missing; run `make da3-env`"):
        Da3Estimator(Da3Params(checkpoint=str(tmp_path)), python=tmp_path / ".venv-da3" / "bin" / "python")


def test_confidence_mask_keeps_each_views_points_from_its_percentile_up() -> None:
    conf = np.stack([np.arange(1, 101, dtype=np.float32).reshape(10, 10), np.full((10, 10), 2.0, np.float32)])
    depth = np.ones_like(conf)
    depth[0, 9, 9] = np.nan
    depth[0, 9, 8] = 0
    scene = Da3Scene(depth, conf, np.zeros((2, 3, 4), np.float32), np.zeros((2, 3, 3), np.float32))
    valid = confident(scene, PERCENTILE)
    assert valid[0].sum() == 60 - 2  # confidence 41 .. 100, less the two bad depths
    assert valid[0].reshape(-1)[:40].sum() == 0
    assert valid[1].all()  # ties at the percentile are kept


def test_world_map_is_the_camera_map_moved_by_the_camera_pose() -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 3, (84, 112)).astype(np.float32)
    valid = rng.random((84, 112)) > 0.3
    k = np.array([[60.0, 0, 55.5], [0, 70.0, 41.5], [0, 0, 1]])
    camera = point_map(depth, valid, Intrinsics(fx=60.0, fy=70.0, cx=55.5, cy=41.5))
    rotation = cv2.Rodrigues(np.array([0.3, -0.5, 0.2]))[0]
    shift = np.array([0.4, -0.2, 1.5])
    world = world_point_map(depth, valid, k, np.hstack([rotation, shift[:, None]]))
    assert world.values.dtype == np.float16 and world.scale == camera.scale
    mask = camera.values[3] > 0
    assert np.array_equal(world.values[3], camera.values[3])
    assert not world.values[:3, ~mask].any()
    back = np.einsum("ij,jhw->ihw", rotation, world.values[:3].astype(np.float64)) + shift[:, None, None] / world.scale
    np.testing.assert_allclose(back[:, mask], camera.values[:3, mask], atol=5e-3)
    identity = world_point_map(depth, valid, k, np.hstack([np.eye(3), np.zeros((3, 1))]))
    assert np.array_equal(identity.values, camera.values)


@pytest.fixture(scope="module")
def tiny_params(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Da3Params]:
    """Parameters for a tiny DA3 built into a temporary directory; its preset's backbone
    module (tests/tiny_da3.py) is on the worker's PYTHONPATH."""
    checkpoint = tmp_path_factory.mktemp("da3") / "tiny-da3"
    subprocess.run(
        [str(DA3_PYTHON), str(TESTS / "tiny_da3.py"), str(checkpoint)],
        check=True,
        capture_output=True,
        env={**os.environ, "DA3_LOG_LEVEL": "ERROR"},
    )
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PYTHONPATH", str(TESTS))
        yield Da3Params(
            checkpoint=str(checkpoint),
            model_id="tiny-da3",
            process_res=SIDE,
            conf_percentile=PERCENTILE,
            batch_frames=3,
            device="cpu",
        )


@pytest.fixture
def frames(write_recording: Callable[..., Path]) -> list[np.ndarray]:
    """Three frames decoded from a tiny recording."""
    return list(iter_video_frames(write_recording("rec-da3", frames=3, width=SIDE, height=SIDE) / VIDEO))


@needs_env
@pytest.mark.slow
def test_da3_point_maps_end_to_end(tiny_params: Da3Params, frames: list[np.ndarray]) -> None:
    estimator = pointmaps.load_estimator(PointMapParams(backend="da3", da3=tiny_params))
    assert estimator is pointmaps.load_estimator(PointMapParams(backend="da3", da3=tiny_params))
    assert (estimator.name, estimator.model_id, estimator.coordinate_frame) == ("da3", "tiny-da3", "world")
    assert estimator.checkpoint_sha256 == sha256_tree(tiny_params.checkpoint)
    with Da3Estimator(tiny_params) as first:
        scene = first.predict(frames)
        maps = first.point_maps(frames, INTRINSICS)
        views = first.estimate(frames, INTRINSICS)
    assert scene.depth.shape == scene.conf.shape == (3, SIDE, SIDE)
    assert scene.extrinsics.shape == (3, 3, 4) and scene.intrinsics.shape == (3, 3, 3)
    for i, view in enumerate(maps):
        assert view.values.shape == (4, 112, 112) and view.values.dtype == np.float16
        valid = scene.conf[i] >= np.percentile(scene.conf[i], PERCENTILE)
        assert np.array_equal(view.values[3] > 0, valid)
        assert view.valid_fraction == pytest.approx(1 - PERCENTILE / 100, abs=0.01)
        rotation, shift = scene.extrinsics[i][:, :3], scene.extrinsics[i][:, 3]
        camera = np.einsum("ij,jhw->ihw", rotation, view.values[:3].astype(np.float64))
        z = camera[2] + shift[2] / view.scale
        assert np.percentile(z[valid], 95) == pytest.approx(1, abs=5e-3)
        np.testing.assert_allclose(z[valid] * view.scale, scene.depth[i][valid], rtol=5e-3)
        assert views[i].depth.shape == (SIDE, SIDE) and views[i].depth.dtype == np.float32
        assert np.array_equal(views[i].valid, valid)
    with Da3Estimator(tiny_params) as second:
        again = second.point_maps(frames, INTRINSICS)
    assert all(np.array_equal(a.values, b.values) and a.scale == b.scale for a, b in zip(maps, again))


@needs_env
@pytest.mark.slow
def test_worker_load_failure_is_reported(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"model_name": "da3-unknown"}))
    with pytest.raises(Da3Error, match=r"cannot load a DA3 checkpoint .*'da3-unknown' is neither built into"):
        Da3Estimator(Da3Params(checkpoint=str(tmp_path), device="cpu")).start()
