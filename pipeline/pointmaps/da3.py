"""Depth Anything 3 backend (``pointmaps.backend: da3``): DA3 in a worker process of its own.

DA3's package pins conflict with ours (../shared/MODELS.md), so it runs in ``.venv-da3``
(``make da3-env``) as :mod:`pipeline.pointmaps.da3_worker`, which :class:`Da3Estimator`
starts once and feeds one scene (a batch of consecutive frames) at a time. DA3 predicts, at
its processed resolution, each view's depth, a confidence (exp + 1, not a probability) and
its camera. A point is valid where the confidence is at least the view's
``conf_percentile``-th percentile (the library keeps those above the 40th) and the depth is
positive and finite.

:meth:`Da3Estimator.point_maps` unprojects through DA3's own cameras, X_world =
R^T (K^-1 [u, v, 1]^T d - t), into the scene's world frame (DA3's reference view), with
:func:`pipeline.pointmaps.point_map`'s resizing and scaling (the view's p95 depth).
:meth:`Da3Estimator.estimate` gives the depth at the frame's size for the generic path.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import io
import json
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NamedTuple, Self, cast

import cv2
import numpy as np

from pipeline.config import Da3Params, PointMapParams
from pipeline.pointmaps import DepthView, EstimatorUnavailable, PointMap, point_map
from schemas.atomic import sha256_tree
from schemas.records import Intrinsics
from schemas.vocab import PointMapFrame

DA3_PYTHON = Path(__file__).resolve().parents[2] / ".venv-da3" / "bin" / "python"
WORKER = Path(__file__).with_name("da3_worker.py")
_STOP_TIMEOUT_S = 30
_LOG_TAIL = 2000


class Da3Error(EstimatorUnavailable):
    """The DA3 environment or checkpoint is missing, or the worker failed."""


class Da3Scene(NamedTuple):
    """DA3's prediction for one scene of N views, at the processed resolution h x w."""

    depth: np.ndarray  # (N, h, w) float32
    conf: np.ndarray  # (N, h, w) float32
    extrinsics: np.ndarray  # (N, 3, 4) world-to-camera [R | t], OpenCV
    intrinsics: np.ndarray  # (N, 3, 3)


def confident(scene: Da3Scene, percentile: float) -> np.ndarray:
    """(N, h, w) validity: confidence at or above the view's ``percentile``, depth positive and finite."""
    threshold = np.percentile(scene.conf.reshape(len(scene.conf), -1), percentile, axis=1)
    return (scene.conf >= threshold[:, None, None]) & np.isfinite(scene.depth) & (scene.depth > 0)


def world_point_map(depth: np.ndarray, valid: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> PointMap:
    """The [X, Y, Z, M] map of one view in the world frame, through its camera ``intrinsics``
    and world-to-camera ``extrinsics`` [R | t].

    :func:`~pipeline.pointmaps.point_map` through the view's own intrinsics gives float16
    camera points divided by the scale s; X_world / s = R^T (X_cam / s - t / s) moves each
    cell (area averaging commutes with this affine map), adding one float16 rounding.
    """
    k = intrinsics.astype(float)
    camera = point_map(depth, valid, Intrinsics(fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2]))
    if camera.scale is None:
        return camera
    rotation, shift = extrinsics[:, :3].astype(np.float64), extrinsics[:, 3] / camera.scale
    world = np.einsum("ji,jhw->ihw", rotation, camera.values[:3].astype(np.float64) - shift[:, None, None])
    values = camera.values.copy()
    values[:3] = np.where(camera.values[3] > 0, world, 0)
    return PointMap(values, camera.scale)


class _Worker:
    """A running :mod:`~pipeline.pointmaps.da3_worker` and the file collecting its stderr."""

    def __init__(self, python: Path, checkpoint: Path, device: str) -> None:
        self.python = python
        self.log = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            [str(python), "-P", str(WORKER), str(checkpoint), device],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.log,
        )
        self.stdin = cast(IO[bytes], self.process.stdin)
        self.stdout = cast(IO[bytes], self.process.stdout)

    def send(self, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        payload = io.BytesIO()
        np.savez(payload, **arrays)
        try:
            self.stdin.write(json.dumps({**header, "nbytes": payload.tell()}).encode() + b"\n")
            self.stdin.write(payload.getvalue())
            self.stdin.flush()
        except BrokenPipeError:
            raise self.exited() from None

    def receive(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        line = self.stdout.readline()
        if not line:
            raise self.exited()
        header = json.loads(line)
        payload = self.stdout.read(header["nbytes"])
        if len(payload) < header["nbytes"]:
            raise self.exited()
        if "error" in header:
            raise Da3Error(f"DA3 worker: {header['error']}")
        return header, dict(np.load(io.BytesIO(payload))) if header["nbytes"] else {}

    def exited(self) -> Da3Error:
        code = self.process.wait()
        self.log.seek(0)
        tail = self.log.read().decode(errors="replace")[-_LOG_TAIL:]
        return Da3Error(f"DA3 worker ({self.python}) exited with code {code}; its stderr ends:\n{tail}")

    def stop(self) -> None:
        with contextlib.suppress(BrokenPipeError):
            self.stdin.close()
        try:
            self.process.wait(timeout=_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.stdout.close()
        self.log.close()


class Da3Estimator:
    """:class:`~pipeline.pointmaps.DepthEstimator` backed by a DA3 worker; a context manager.

    The worker starts on first use (or on ``with``) and stops on :meth:`close`, or when
    this process ends (its input closes).
    """

    name = "da3"

    def __init__(self, params: Da3Params, python: Path = DA3_PYTHON) -> None:
        self.checkpoint = Path(params.checkpoint).resolve()
        if not (self.checkpoint / "config.json").is_file():
            raise Da3Error(
                f"DA3 checkpoint not found: {params.checkpoint} (params key pointmaps.da3.checkpoint) "
                "is not a directory with a config.json"
            )
        if not python.is_file():
            raise Da3Error(f"DA3 environment not found: {python} is missing; run `make da3-env` to create .venv-da3")
        self.params = params
        self.python = python
        self.model_id = params.model_id
        self.checkpoint_sha256: str | None = sha256_tree(self.checkpoint)
        self.batch_frames = params.batch_frames
        self.coordinate_frame = PointMapFrame.WORLD  # X_world of the scene DA3 reconstructs per batch
        self.device: str | None = None
        self._worker: _Worker | None = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def start(self) -> None:
        """Start the worker and wait until it has loaded the checkpoint (no-op when running)."""
        self._running()

    def close(self) -> None:
        """Stop the worker (no-op when not running)."""
        if self._worker is not None:
            worker, self._worker = self._worker, None
            worker.stop()

    def predict(self, frames_rgb: Sequence[np.ndarray]) -> Da3Scene:
        """DA3's depth, confidence and cameras of RGB uint8 (H, W, 3) frames seen as one scene."""
        worker = self._running()
        worker.send({"process_res": self.params.process_res}, {"frames": np.stack(frames_rgb).astype(np.uint8)})
        _, arrays = worker.receive()
        return Da3Scene(**arrays)

    def estimate(self, frames_rgb: Sequence[np.ndarray], intrinsics: Intrinsics) -> list[DepthView]:
        """Depth (bilinear) and validity (nearest) resized to the frames' size; DA3 predicts
        its own cameras, so ``intrinsics`` are not used."""
        scene = self.predict(frames_rgb)
        h, w = frames_rgb[0].shape[:2]
        return [
            DepthView(
                cv2.resize(depth, (w, h), interpolation=cv2.INTER_LINEAR),
                cv2.resize(valid.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0,
            )
            for depth, valid in zip(scene.depth, confident(scene, self.params.conf_percentile))
        ]

    def point_maps(self, frames_rgb: Sequence[np.ndarray], intrinsics: Intrinsics) -> list[PointMap]:
        """One world-frame map per frame, through DA3's predicted cameras (see
        :func:`world_point_map`); ``intrinsics`` are not used."""
        scene = self.predict(frames_rgb)
        valid = confident(scene, self.params.conf_percentile)
        return [world_point_map(*view) for view in zip(scene.depth, valid, scene.intrinsics, scene.extrinsics)]

    def _running(self) -> _Worker:
        if self._worker is None:
            worker = _Worker(self.python, self.checkpoint, self.params.device)
            try:
                header, _ = worker.receive()
            except Da3Error:
                worker.stop()
                raise
            self._worker, self.device = worker, header["device"]
        return self._worker


@functools.cache
def _process_estimator(params: Da3Params) -> Da3Estimator:
    estimator = Da3Estimator(params)
    atexit.register(estimator.close)
    return estimator


def load_estimator(params: PointMapParams) -> Da3Estimator:
    """This process's estimator for ``params.da3``: the stage asks once per episode, the worker starts once."""
    return _process_estimator(params.da3)
