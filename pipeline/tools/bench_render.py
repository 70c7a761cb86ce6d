"""Throughput benchmarks: numbers for the README, never asserted by tests."""

from __future__ import annotations

import time

import numpy as np

from pipeline.config import Params
from pipeline.phantom.anatomy import START_MM, build_anatomy
from pipeline.phantom.camera import CameraModel, TipState, tip_pose
from pipeline.phantom.render import Scene, render
from schemas.vocab import OpeningShape, Organ


def bench_render(params: Params, frames: int) -> dict[str, float]:
    """Frames per second of the renderer at the sample resolution, per organ, on one core."""
    camera = CameraModel.from_fov(params.sample.width, params.sample.height, params.phantom.fov_deg)
    result = {}
    for organ in Organ:
        anatomy = build_anatomy(organ, OpeningShape.IRREGULAR, 2, 1, params.phantom, np.random.default_rng(0))
        scene = Scene(anatomy, camera, params.phantom)
        path = np.linspace(START_MM, anatomy.stenosis.exit_mm + 20, frames)
        render(scene, tip_pose(TipState(path[0]), anatomy, params.motors), path[0], 0)  # warm-up
        start = time.perf_counter()
        for i, s in enumerate(path):
            state = TipState(float(s), 6 * np.sin(i / 9), 4 * np.cos(i / 7))
            render(scene, tip_pose(state, anatomy, params.motors), state.s_mm, i)
        result[organ.value] = frames / (time.perf_counter() - start)
    return result
