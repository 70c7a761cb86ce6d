"""The phantom simulator's geometry, camera mapping, opening shapes and determinism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.config import load_params
from pipeline.phantom.anatomy import BEND_GAP_MM, DS_MM, build_anatomy, opening_profile
from pipeline.phantom.camera import CameraModel, TipState, apply_motor_command, tip_pose
from pipeline.phantom.render import FIRST_POLYP, LUMEN, LUMEN_DEPTH_RADII, STENOSIS, Scene, opening_plane_mm, render
from pipeline.phantom.simulator import TipDrift
from pipeline.rules.motor_command import MOTOR_COMMANDS, motor_command
from schemas.vocab import OPENING_SHAPE_CLASSES, MotionAction, OpeningShape, Organ

PARAMS = load_params("params.yaml")
CAMERA = CameraModel.from_fov(128, 104, PARAMS.phantom.fov_deg)


def _anatomy(organ=Organ.COLON, shape=OpeningShape.CIRCULAR, polyps=2, seed=7):
    return build_anatomy(organ, shape, polyps, 1, PARAMS.phantom, np.random.default_rng(seed))


def _view(anatomy, state):
    pose = tip_pose(state, anatomy, PARAMS.motors)
    return pose, render(Scene(anatomy, CAMERA, PARAMS.phantom), pose, state.s_mm, noise_seed=1)


def _world_points(pose, depth):
    """Unproject a z-depth map to world coordinates (H, W, 3)."""
    v, u = np.mgrid[0 : CAMERA.height, 0 : CAMERA.width]
    cam = np.stack([(u - CAMERA.cx) / CAMERA.fx * depth, (v - CAMERA.cy) / CAMERA.fy * depth, depth], -1)
    return cam @ pose.rotation.T + pose.position


def _arc_length(anatomy, points):
    """Arc length of the nearest centreline sample of each world point."""
    d = np.linalg.norm(points[:, None, :] - anatomy.centre[None, ::2, :], axis=2)
    return np.argmin(d, axis=1) * 2 * DS_MM


def test_masks_agree_with_depth():
    anatomy = _anatomy(Organ.ESOPHAGUS)
    polyp = anatomy.polyps[0]
    state = TipState(polyp.s_mm - 18.0)
    pose, frame = _view(anatomy, state)
    world = _world_points(pose, frame.depth)
    ids = frame.instances

    wall = ids == 0
    assert (frame.depth[wall] > 0).all(), "every wall pixel has a depth"
    for index, p in enumerate(anatomy.polyps):
        sel = ids == FIRST_POLYP + index
        if not sel.any():
            continue
        c, _, n, b = anatomy.frame_at(p.s_mm)
        centre = c + anatomy.radius_at(p.s_mm, p.theta) * (np.cos(p.theta) * n + np.sin(p.theta) * b)
        dist = np.linalg.norm(world[sel] - centre, axis=1)
        assert dist.max() < 1.6 * p.radius_mm, "polyp pixels unproject onto the polyp"
    lumen = (ids == LUMEN) & (frame.depth > 0)
    assert lumen.any()
    s_lumen = _arc_length(anatomy, world[lumen])
    assert (s_lumen >= state.s_mm + LUMEN_DEPTH_RADII * anatomy.normal_radius_mm - 2.0).all()
    not_lumen = (ids == 0) & (frame.depth > 0)
    assert np.median(_arc_length(anatomy, world[not_lumen])) < state.s_mm + LUMEN_DEPTH_RADII * anatomy.normal_radius_mm

    state = TipState(anatomy.stenosis.entry_mm - 20.0)
    pose, frame = _view(anatomy, state)
    opening = (frame.instances == STENOSIS) & (frame.depth > 0)
    assert opening.any()
    plane = opening_plane_mm(anatomy, state.s_mm)
    s_open = _arc_length(anatomy, _world_points(pose, frame.depth)[opening])
    assert (s_open >= plane - 1.5).all(), "opening pixels see past the opening plane"


def _centroid(mask):
    ys, xs = np.nonzero(mask)
    return xs.mean() - (mask.shape[1] - 1) / 2, ys.mean() - (mask.shape[0] - 1) / 2


@pytest.mark.parametrize(
    "action", [a for a in MotionAction if a not in (MotionAction.FORWARD, MotionAction.BACKWARD, MotionAction.STOP)]
)
def test_steering_moves_the_view_as_the_mapping_says(action):
    anatomy = _anatomy(Organ.ESOPHAGUS, polyps=0)
    start = TipState(anatomy.stenosis.entry_mm - 30.0)
    _, before = _view(anatomy, start)
    state = start
    for _ in range(6):
        state = apply_motor_command(state, motor_command(action), anatomy, PARAMS.motors)
    _, after = _view(anatomy, state)
    (x0, y0), (x1, y1) = _centroid(before.instances == STENOSIS), _centroid(after.instances == STENOSIS)
    command = MOTOR_COMMANDS[action]
    # Turning the tip right moves the scene left in the image; turning it up moves it down.
    assert np.sign(x1 - x0) == -command.yaw or command.yaw == 0 and abs(x1 - x0) < 1.0
    assert np.sign(y1 - y0) == command.pitch or command.pitch == 0 and abs(y1 - y0) < 1.0
    assert state.s_mm == start.s_mm


def test_axial_actions_translate_along_the_lumen():
    anatomy = _anatomy(Organ.ESOPHAGUS, polyps=0)
    start = TipState(anatomy.stenosis.entry_mm - 30.0)
    step = PARAMS.motors.axial_mm_per_frame
    forward = apply_motor_command(start, motor_command(MotionAction.FORWARD), anatomy, PARAMS.motors)
    backward = apply_motor_command(start, motor_command(MotionAction.BACKWARD), anatomy, PARAMS.motors)
    stop = apply_motor_command(start, motor_command(MotionAction.STOP), anatomy, PARAMS.motors)
    assert forward.s_mm == pytest.approx(start.s_mm + step)
    assert backward.s_mm == pytest.approx(start.s_mm - step)
    assert stop == start
    near = start
    for _ in range(20):
        near = apply_motor_command(near, motor_command(MotionAction.FORWARD), anatomy, PARAMS.motors)
    area = lambda state: np.count_nonzero(_view(anatomy, state)[1].instances == STENOSIS)  # noqa: E731
    assert area(near) > area(start), "moving forward enlarges the opening"


def test_canonical_motor_commands():
    assert set(MOTOR_COMMANDS) == set(MotionAction)
    assert motor_command("stop") == (0, 0, 0, 0)
    assert motor_command("forward").axial == 1 and motor_command("backward").axial == -1
    fwd = motor_command("forward")
    assert fwd.axial_a == -fwd.axial_b, "the two axial motors counter-rotate"
    for action in ("up_left", "up_right", "down_left", "down_right"):
        vertical, horizontal = action.split("_")
        combined = motor_command(action)
        assert combined.yaw == motor_command(horizontal).yaw
        assert combined.pitch == motor_command(vertical).pitch
    assert len({tuple(c) for c in MOTOR_COMMANDS.values()}) == len(MotionAction)


def _shape_stats(mask):
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)
    (_, _), (w, h), _ = cv2.minAreaRect(c)
    hull = cv2.convexHull(c)
    return max(w, h) / max(min(w, h), 1e-6), cv2.contourArea(c) / max(cv2.contourArea(hull), 1e-6)


@pytest.mark.parametrize("shape", OPENING_SHAPE_CLASSES)
def test_every_opening_shape_can_be_produced(shape):
    anatomy = _anatomy(Organ.ESOPHAGUS, shape, polyps=0, seed=3)
    _, frame = _view(anatomy, TipState(anatomy.stenosis.entry_mm - 12.0))
    opening = frame.instances == STENOSIS
    assert opening.sum() > 30
    profile = opening_profile(shape, 1.0, np.random.default_rng(0))
    theta = np.linspace(-np.pi, np.pi, len(profile), endpoint=False)
    polygon = np.stack([profile * np.cos(theta), profile * np.sin(theta)], 1)
    mask = np.zeros((400, 400), np.uint8)
    cv2.fillPoly(mask, [np.rint(polygon * 80 + 200).astype(np.int32)], 1)
    aspect, solidity = _shape_stats(mask)
    if shape is OpeningShape.CIRCULAR:
        assert aspect < 1.1 and solidity > 0.97
    elif shape is OpeningShape.ELLIPTICAL:
        assert 1.5 < aspect < 2.5 and solidity > 0.97
    elif shape is OpeningShape.SLIT_LIKE:
        assert aspect > 5
    elif shape is OpeningShape.CRESCENT:
        assert solidity < 0.85
    else:
        assert solidity < 0.97 and aspect < 2.5
    r_aspect, _ = _shape_stats(opening)
    if shape is OpeningShape.SLIT_LIKE:
        assert r_aspect > 2.5, "a slit renders elongated"


def test_renders_are_deterministic_per_seed():
    a1, a2, a3 = _anatomy(seed=11), _anatomy(seed=11), _anatomy(seed=12)
    state = TipState(60.0, 5.0, -3.0)
    _, f1 = _view(a1, state)
    _, f2 = _view(a2, state)
    _, f3 = _view(a3, state)
    assert np.array_equal(f1.rgb, f2.rgb) and np.array_equal(f1.depth, f2.depth)
    assert np.array_equal(f1.instances, f2.instances)
    assert not np.array_equal(f1.rgb, f3.rgb)


def test_the_view_rolls_as_the_shaft_advances_and_the_bend_rolls_with_it():
    """The roll drifts only while the tip advances, seeded by the motion seed; the bending
    planes turn with the view, so a steering command still moves the image as the mapping says."""
    tip = PARAMS.phantom.tip
    drifts = [TipDrift(tip, 5), TipDrift(tip, 5), TipDrift(tip, 6)]
    rolls = [np.cumsum([d.step(0.55)[2] for _ in range(400)]) for d in drifts]
    assert np.array_equal(rolls[0], rolls[1]) and not np.array_equal(rolls[0], rolls[2])
    assert np.ptp(rolls[0]) > 45.0, "over 220 mm the view turns well round"
    assert TipDrift(tip, 5).step(0.0) == (0.0, 0.0, 0.0), "no advance, no drift"
    still = TipDrift(tip.model_copy(update={"roll_drift_deg_per_mm": (0.0, 0.0), "roll_walk_deg": 0.0}), 5)
    assert all(still.step(0.55)[2] == 0.0 for _ in range(50))
    anatomy = _anatomy()
    state = TipState(40.0, 10.0, 0.0, 30.0)
    rolled = apply_motor_command(state, motor_command(MotionAction.STOP), anatomy, PARAMS.motors, 1.0, (0, 0, 200))
    assert rolled.roll_deg == pytest.approx(-130.0) and (rolled.yaw_deg, rolled.pitch_deg) == (10.0, 0.0)
    a, b = tip_pose(state, anatomy, PARAMS.motors), tip_pose(rolled, anatomy, PARAMS.motors)
    bend, turn = np.deg2rad(10.0), np.deg2rad(160.0)
    expected = np.cos(bend) ** 2 + np.sin(bend) ** 2 * np.cos(turn)
    assert b.rotation[:, 2] @ a.rotation[:, 2] == pytest.approx(expected, abs=1e-6), "the tip turned about the shaft"
    stalled = TipDrift(tip, 5)
    assert stalled.step(0.0, 0.55)[:2] == (0.0, 0.0) and stalled.step(0.0, 0.55)[2] != 0.0, "a stalled push twists"


def test_lens_haze_changes_pixels_not_ground_truth():
    anatomy = _anatomy()
    pose = tip_pose(TipState(40.0), anatomy, PARAMS.motors)
    scene = Scene(anatomy, CAMERA, PARAMS.phantom)
    clear, fogged = render(scene, pose, 40.0, 1), render(scene, pose, 40.0, 1, haze=0.8)
    assert np.array_equal(clear.depth, fogged.depth) and np.array_equal(clear.instances, fogged.instances)
    assert cv2.Laplacian(fogged.rgb, cv2.CV_64F).var() < cv2.Laplacian(clear.rgb, cv2.CV_64F).var()


@pytest.mark.parametrize("organ", list(Organ))
def test_bends_are_separate_flexures(organ):
    """No two bends overlap (their turns would add up to one compound bend beyond the organ's
    range): straight lumen of at least BEND_GAP_MM between them, each angle within its range,
    and none so sharp that the centreline turns tighter than the lumen's radius."""
    op = getattr(PARAMS.phantom, organ.value)
    for seed in range(40):
        bends = sorted(_anatomy(organ, seed=seed).bends, key=lambda b: b.s_mm)
        assert all(op.bend_angle_deg[0] <= b.angle_deg <= op.bend_angle_deg[1] for b in bends)
        assert all(b.length_mm / (2 * np.deg2rad(b.angle_deg)) >= op.radius_mm - 1e-9 for b in bends)
        for a, b in zip(bends, bends[1:]):
            assert b.s_mm - b.length_mm / 2 - (a.s_mm + a.length_mm / 2) >= BEND_GAP_MM - 1e-9, (organ, seed)
