"""Zero-shot domain shifts: each changes the pixels, and the ground truth stays the shifted scene's own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.config import load_params
from pipeline.phantom.camera import CameraModel, TipState, tip_pose
from pipeline.phantom.episode import RecordingSpec, build_phantom, entrance_pose, phantom_simulator
from pipeline.phantom.raymarch import RayMarcher
from pipeline.phantom.render import Scene, render
from pipeline.phantom.shifts import crypt_pattern, shifted_params, wall_motion
from schemas.vocab import DomainShift, OpeningShape, Organ

PARAMS = load_params("params.yaml").model_copy(
    update={"sample": load_params("params.yaml").sample.model_copy(update={"width": 128, "height": 104})}
)
SPEC = RecordingSpec("sim-shift-colon", Organ.COLON, OpeningShape.IRREGULAR, 1, 1, seed=11)


def _frame(params, frame=0, s_mm=60.0):
    """The phantom of SPEC under ``params``, seen from a fixed state at ``frame``."""
    sim = phantom_simulator(SPEC, params, motion_seed=3, start=TipState(s_mm, 4.0, -3.0, 20.0))
    sim.frame_index = frame
    return sim, sim.observe()


@pytest.mark.parametrize("shift", list(DomainShift))
def test_each_shift_changes_the_pixels(shift):
    _, plain = _frame(PARAMS, frame=17)
    _, shifted = _frame(shifted_params(PARAMS, shift), frame=17)
    diff = np.abs(plain.render.rgb.astype(int) - shifted.render.rgb.astype(int)).mean()
    assert diff > 3.0, f"{shift}: the shifted frame looks like the plain one (mean |diff| {diff:.2f})"


@pytest.mark.parametrize("shift", [DomainShift.TEXTURE, DomainShift.REFLECTION])
def test_appearance_shifts_keep_the_ground_truth(shift):
    plain_sim, plain = _frame(PARAMS, frame=17)
    shifted_sim, shifted = _frame(shifted_params(PARAMS, shift), frame=17)
    assert np.array_equal(plain.render.depth, shifted.render.depth)
    assert np.array_equal(plain.render.instances, shifted.render.instances)
    assert plain.wall_clearance_mm == shifted.wall_clearance_mm
    assert np.array_equal(plain_sim.anatomy.radius, shifted_sim.anatomy.radius), "the geometry is the same phantom's"


def test_the_wet_film_moves_and_the_texture_is_seeded():
    params = shifted_params(PARAMS, DomainShift.REFLECTION)
    _, a = _frame(params, frame=10)
    _, b = _frame(params, frame=11)
    assert np.array_equal(a.render.depth, b.render.depth)
    assert not np.array_equal(a.render.rgb, b.render.rgb), "the glints move from frame to frame"
    texture = shifted_params(PARAMS, DomainShift.TEXTURE)
    assert np.array_equal(build_phantom(SPEC, texture).albedo, build_phantom(SPEC, texture).albedo)
    pattern = crypt_pattern((64, 96), 5)
    assert pattern.min() >= 0 and pattern.max() <= 1 and pattern.std() > 0.1


def test_deformation_moves_the_wall_and_its_ground_truth():
    """The moved wall's depth and masks are exactly those of a static phantom whose radius table is
    the moved one at that frame; its clearance is measured to the moved wall."""
    params = shifted_params(PARAMS, DomainShift.DEFORMATION)
    frame = 9
    sim, moved = _frame(params, frame=frame)
    _, plain = _frame(PARAMS, frame=frame)
    assert not np.array_equal(moved.render.depth, plain.render.depth)

    anatomy, shift = sim.anatomy, params.phantom.shift
    s = np.arange(anatomy.n_rows)[:, None] * 0.5
    factor, d_s, d_theta = wall_motion(shift, s, sim.scene.theta[None, :], frame)
    static = dataclasses.replace(
        anatomy,
        radius=anatomy.radius * factor,
        radius_ds=anatomy.radius_ds * factor + anatomy.radius * d_s,
        radius_dtheta=anatomy.radius_dtheta * factor + anatomy.radius * d_theta,
    )
    scene = Scene(static, sim.scene.camera, PARAMS.phantom)
    reference = render(scene, moved.pose, moved.state.s_mm, 0)
    assert np.array_equal(moved.render.depth, reference.depth)
    assert np.array_equal(moved.render.instances, reference.instances)
    assert moved.wall_clearance_mm != plain.wall_clearance_mm

    marched = RayMarcher(scene).hits(moved.pose, moved.state.s_mm)
    wall = np.isfinite(marched.z) & (moved.render.depth > 0)
    assert np.median(np.abs(marched.z[wall] - moved.render.depth[wall])) < 0.05, "the moved mesh is the moved tube"


def test_the_view_shift_changes_the_lens_and_the_entrance():
    params = shifted_params(PARAMS, DomainShift.VIEW)
    sim, view = _frame(params)
    assert sim.scene.camera.fx != CameraModel.from_fov(128, 104, PARAMS.phantom.fov_deg).fx
    bend = params.zero_shot.view.entrance_bend_deg
    poses = [entrance_pose(dataclasses.replace(SPEC, seed=seed), params) for seed in range(40)]
    assert max(max(abs(p.yaw_deg), abs(p.pitch_deg)) for p in poses) > PARAMS.phantom.tip.entrance_bend_deg
    assert all(abs(p.yaw_deg) <= bend and abs(p.pitch_deg) <= bend for p in poses)
    scene = sim.scene
    pose = tip_pose(view.state, sim.anatomy, params.motors)
    marched = RayMarcher(scene).hits(pose, view.state.s_mm)
    wall = np.isfinite(marched.z) & (view.render.depth > 0)
    assert np.median(np.abs(marched.z[wall] - view.render.depth[wall])) < 0.05, "depth is the shifted camera's"
