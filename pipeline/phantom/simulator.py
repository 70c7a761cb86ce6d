"""The closed-loop phantom: a tip state, motor commands in, rendered views out.

The same object serves the sample writer (driven by the scripted teleoperator) and,
later, the robot-trial stage (driven by a policy through the canonical motor commands).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.config import MotorParams, PhantomParams, TipParams
from pipeline.phantom.anatomy import DS_MM, N_THETA, Anatomy
from pipeline.phantom.camera import (
    MIN_WALL_GAP_MM,
    CameraModel,
    Pose,
    TipState,
    advance_fraction,
    apply_motor_command,
    lumen_angle_deg,
    tip_pose,
)
from pipeline.phantom.render import RenderResult, Scene, render
from pipeline.rules.motor_command import MotorCommand

CONTACT_LOOKAHEAD_MM = 3.0  # wall within this far ahead of the tip counts for clearance


@dataclass(frozen=True)
class SimulatorView:
    """One rendered frame with the tip's state, pose, clearances and contacts (the simulator's ground truth)."""

    frame_index: int
    state: TipState
    pose: Pose
    render: RenderResult
    wall_clearance_mm: float  # tip to the nearest wall point around it
    polyp_clearance_mm: float  # tip to the nearest polyp surface (inf without polyps)
    wall_contact: bool
    polyp_contact: bool
    lumen_angle_deg: float  # the camera's axis to the way ahead (forward pushes stall at phantom.tip.stall_angle_deg)


def _polyp_surface(anatomy: Anatomy) -> np.ndarray:
    """World points on every polyp's surface (for contact distances)."""
    points = []
    for p in anatomy.polyps:
        for s in np.linspace(p.s_mm - p.radius_mm, p.s_mm + p.radius_mm, 9):
            c, _, n, b = anatomy.frame_at(s)
            for dth in np.linspace(-1, 1, 9) * p.radius_mm / anatomy.normal_radius_mm:
                th = p.theta + dth
                r = float(anatomy.radius_at(s, th))
                points.append(c + r * (np.cos(th) * n + np.sin(th) * b))
    return np.asarray(points).reshape(-1, 3)


class TipDrift:
    """The drift of an advancing tip, seeded. The heading: over each stretch of
    ``drift_stretch_mm`` (the shaft's loop settling one way, then another) a rate and a
    direction drawn anew, plus a random walk. The view's roll (the shaft twisting as it is
    pushed in, as loops form and the operator torques it): over each stretch of
    ``roll_drift_stretch_mm`` of shaft a rate and a sign drawn anew, plus a random walk, from
    a stream of its own."""

    def __init__(self, params: TipParams, seed: int):
        self.params = params
        self.rng = np.random.default_rng([seed, 7])
        self.roll_rng = np.random.default_rng([seed, 8])
        self._new_stretch()
        self._new_roll_stretch()

    def _new_stretch(self) -> None:
        p = self.params
        self.rate = float(self.rng.uniform(*p.drift_deg_per_mm))
        self.direction = float(self.rng.uniform(-np.pi, np.pi))
        self.stretch_left_mm = float(self.rng.uniform(*p.drift_stretch_mm))

    def _new_roll_stretch(self) -> None:
        p, rng = self.params, self.roll_rng
        self.roll_rate = float(rng.uniform(*p.roll_drift_deg_per_mm)) * (1.0 if rng.random() < 0.5 else -1.0)
        self.roll_stretch_left_mm = float(rng.uniform(*p.roll_drift_stretch_mm))

    def step(self, advanced_mm: float, inserted_mm: float | None = None) -> tuple[float, float, float]:
        """(yaw, pitch, roll) change in degrees: the heading's over ``advanced_mm`` of the tip's
        forward motion, the roll's over ``inserted_mm`` of shaft pushed in (default the same;
        a push the stalled tip does not follow still twists the shaft, as its loop grows)."""
        return (*self._heading(advanced_mm), self._roll(advanced_mm if inserted_mm is None else inserted_mm))

    def _heading(self, advanced_mm: float) -> tuple[float, float]:
        if advanced_mm <= 0:
            return 0.0, 0.0
        p = self.params
        self.stretch_left_mm -= advanced_mm
        if self.stretch_left_mm <= 0:
            self._new_stretch()
        noise = self.rng.normal(0.0, p.drift_walk_deg * np.sqrt(advanced_mm), size=2)
        rate = self.rate * advanced_mm
        return rate * np.cos(self.direction) + float(noise[0]), rate * np.sin(self.direction) + float(noise[1])

    def _roll(self, inserted_mm: float) -> float:
        if inserted_mm <= 0:
            return 0.0
        self.roll_stretch_left_mm -= inserted_mm
        if self.roll_stretch_left_mm <= 0:
            self._new_roll_stretch()
        walk = self.roll_rng.normal(0.0, self.params.roll_walk_deg * np.sqrt(inserted_mm))
        return self.roll_rate * inserted_mm + float(walk)


class PhantomSimulator:
    """A phantom, an endoscope at its entrance, and the physics of one step."""

    def __init__(
        self,
        anatomy: Anatomy,
        camera: CameraModel,
        phantom: PhantomParams,
        motors: MotorParams,
        start: TipState,
        motion_seed: int,
    ):
        self.anatomy, self.motors = anatomy, motors
        self.scene = Scene(anatomy, camera, phantom)
        self.state = start
        self.frame_index = 0
        self.tip = phantom.tip
        self._noise_seed = motion_seed
        self._drift = TipDrift(phantom.tip, motion_seed)
        self._polyp_points = _polyp_surface(anatomy)

    def observe(self, haze: float = 0.0) -> SimulatorView:
        """Render the current frame and measure the tip's clearances."""
        pose = tip_pose(self.state, self.anatomy, self.motors)
        seed = self._noise_seed * 100_003 + self.frame_index
        frame = render(self.scene, pose, self.state.s_mm, seed, haze, frame=self.frame_index)
        wall = self._wall_clearance(pose)
        polyp = (
            float(np.min(np.linalg.norm(self._polyp_points - pose.position, axis=1)))
            if len(self._polyp_points)
            else float("inf")
        )
        return SimulatorView(
            self.frame_index,
            self.state,
            pose,
            frame,
            wall,
            polyp,
            wall <= MIN_WALL_GAP_MM + 1e-6,
            polyp <= MIN_WALL_GAP_MM,
            lumen_angle_deg(pose, self.state.s_mm, self.anatomy, self.tip),
        )

    def step(self, command: MotorCommand) -> None:
        """Execute one frame's motor command: a forward push advances as far as the tip points
        down the lumen, the advancing tip's heading drifts, and the pushed shaft rolls the view."""
        advance = 1.0
        if command.axial > 0:
            pose = tip_pose(self.state, self.anatomy, self.motors)
            advance = advance_fraction(lumen_angle_deg(pose, self.state.s_mm, self.anatomy, self.tip), self.tip)
        pushed_mm = max(command.axial, 0.0) * self.motors.axial_mm_per_frame
        drift = self._drift.step(pushed_mm * advance, pushed_mm)
        self.state = apply_motor_command(self.state, command, self.anatomy, self.motors, advance, drift)
        self.frame_index += 1

    def _wall_clearance(self, pose: Pose) -> float:
        rows = np.arange(
            self.anatomy.row(self.state.s_mm), self.anatomy.row(self.state.s_mm + CONTACT_LOOKAHEAD_MM) + 1
        )
        theta = np.linspace(-np.pi, np.pi, N_THETA, endpoint=False)
        r = self.scene.wall_radius(rows, self.frame_index)
        u, v = pose.lateral_mm
        ds = rows * DS_MM - self.state.s_mm
        dist = np.sqrt((r * np.cos(theta) - u) ** 2 + (r * np.sin(theta) - v) ** 2 + ds[:, None] ** 2)
        return float(dist.min())
