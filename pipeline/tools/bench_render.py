"""Throughput benchmarks: numbers for the README, never asserted by tests."""

from __future__ import annotations

import time

import cv2
import numpy as np

from pipeline.config import Params
from pipeline.phantom.anatomy import START_MM, build_anatomy
from pipeline.phantom.camera import CameraModel, Pose, TipState, tip_pose
from pipeline.phantom.raymarch import RayMarcher
from pipeline.phantom.render import Scene, render
from schemas.vocab import OpeningShape, Organ


def _frames_per_s(scene: Scene, states: list[TipState], poses: list[Pose], marcher: RayMarcher | None) -> float:
    """Render every pose once (after a warm-up that compiles); with ``marcher``, on its surface."""

    def one(i: int) -> None:
        hits = marcher.hits(poses[i], states[i].s_mm) if marcher else None
        render(scene, poses[i], states[i].s_mm, i, hits=hits)

    one(0)
    start = time.perf_counter()
    for i in range(len(states)):
        one(i)
    return len(states) / (time.perf_counter() - start)


def bench_render(params: Params, frames: int) -> dict[str, dict[str, float]]:
    """Frames per second at the sample resolution, per organ, on one core: the renderer
    (mesh rasteriser) and, on the same path, the ray marcher it replaced."""
    cv2.setNumThreads(1)  # one core: OpenCV's remap would otherwise use them all
    camera = CameraModel.from_fov(params.sample.width, params.sample.height, params.phantom.fov_deg)
    result = {}
    for organ in Organ:
        anatomy = build_anatomy(organ, OpeningShape.IRREGULAR, 2, 1, params.phantom, np.random.default_rng(0))
        scene = Scene(anatomy, camera, params.phantom)
        path = np.linspace(START_MM, anatomy.stenosis.exit_mm + 20, frames)
        states = [TipState(float(s), 6 * np.sin(i / 9), 4 * np.cos(i / 7)) for i, s in enumerate(path)]
        poses = [tip_pose(state, anatomy, params.motors) for state in states]
        result[organ.value] = {
            "raster": _frames_per_s(scene, states, poses, None),
            "ray_march": _frames_per_s(scene, states, poses, RayMarcher(scene)),
        }
    return result
