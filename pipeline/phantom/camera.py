"""The endoscope: a pinhole camera at the tip of a 3-DoF bending section.

The tip state is (s, yaw, pitch, roll): insertion depth along the lumen centreline, the
bending angles relative to the lumen's local frame, and the roll of the view about the
shaft (drawn at the entrance, then drifting as the advancing shaft twists; the bending
planes turn with the camera, so ``right`` always moves the image right). Motor commands (the canonical mapping of
``pipeline.rules.motor_command``) change that state; ``tip_pose`` turns it into a camera
pose. Pushing forward advances the tip only as far as it points down the lumen
(``advance_fraction``). Camera axes: x right, y down, z forward (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pipeline.config import MotorParams, TipParams
from pipeline.phantom.anatomy import Anatomy
from pipeline.rules.motor_command import MotorCommand

MIN_WALL_GAP_MM = 0.3  # the soft wall pushes the tip back: it never penetrates further


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> "CameraModel":
        f = (width / 2) / np.tan(np.deg2rad(fov_deg) / 2)
        return cls(width, height, float(f), float(f), width / 2 - 0.5, height / 2 - 0.5)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @cached_property
    def rays(self) -> np.ndarray:
        """(H*W, 3) unit ray directions in camera coordinates, row-major over pixels."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, float)], -1)
        d = d.reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3) with z > 0."""
        p = np.atleast_2d(points_cam)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], 1)


@dataclass(frozen=True)
class TipState:
    s_mm: float
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0


@dataclass(frozen=True)
class Pose:
    position: np.ndarray  # (3,) world mm
    rotation: np.ndarray  # (3, 3) columns: camera x, y, z axes in world coordinates
    lateral_mm: np.ndarray  # (2,) tip offset from the centreline in the local (N, B) plane


def _bend_rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Camera axes in the local (N, B, T) frame: yaw turns z toward +x, pitch toward -y."""
    y, p = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    r_yaw = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    r_pitch = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return r_yaw @ r_pitch


def _roll(roll_deg: float) -> np.ndarray:
    """Rotation about the camera's z axis: the view's x axis turned from N toward B."""
    c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def tip_pose(state: TipState, anatomy: Anatomy, motors: MotorParams) -> Pose:
    """Camera pose of a tip state; the bent tip moves sideways, never into the wall."""
    centre, t, n, b = anatomy.frame_at(state.s_mm)
    roll = _roll(state.roll_deg)
    bent = np.array([np.sin(np.deg2rad(state.yaw_deg)), -np.sin(np.deg2rad(state.pitch_deg))])
    lateral = 0.5 * motors.bend_length_mm * (roll[:2, :2] @ bent)
    rho = float(np.hypot(*lateral))
    if rho > 0:
        wall = float(anatomy.radius_at(state.s_mm, np.arctan2(lateral[1], lateral[0])))
        limit = max(wall - MIN_WALL_GAP_MM, 0.0)
        if rho > limit:
            lateral = lateral * (limit / rho)
    local = np.stack([n, b, t], axis=1)
    rotation = local @ roll @ _bend_rotation(state.yaw_deg, state.pitch_deg)
    return Pose(centre + lateral[0] * n + lateral[1] * b, rotation, lateral)


def lumen_angle_deg(pose: Pose, s_mm: float, anatomy: Anatomy, tip: TipParams) -> float:
    """Angle between the camera's axis and the way ahead (the centreline ``lookahead_radii`` on)."""
    ahead, *_ = anatomy.frame_at(s_mm + tip.lookahead_radii * anatomy.normal_radius_mm)
    way = ahead - pose.position
    cos = float(pose.rotation[:, 2] @ way) / max(float(np.linalg.norm(way)), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def advance_fraction(angle_deg: float, tip: TipParams) -> float:
    """Share of a forward push that advances the tip: all of it up to ``free_angle_deg`` off
    the way ahead, falling linearly to none at ``stall_angle_deg`` (the tip pushes into the wall)."""
    return float(np.clip((tip.stall_angle_deg - angle_deg) / (tip.stall_angle_deg - tip.free_angle_deg), 0.0, 1.0))


def apply_motor_command(
    state: TipState,
    command: MotorCommand,
    anatomy: Anatomy,
    motors: MotorParams,
    advance: float = 1.0,
    drift_deg: tuple[float, float] | tuple[float, float, float] = (0.0, 0.0),
) -> TipState:
    """The tip state one frame after executing a canonical motor command; a forward push
    moves ``advance`` of its stroke and the tip drifts by ``drift_deg`` (yaw, pitch and,
    when given, the view's roll; the bend turns with the view, as a twisted shaft turns it)."""
    limit = motors.max_bend_deg
    axial = command.axial * motors.axial_mm_per_frame * (advance if command.axial > 0 else 1.0)
    return TipState(
        s_mm=float(np.clip(state.s_mm + axial, 1.0, anatomy.length_mm - 20.0)),
        yaw_deg=float(np.clip(state.yaw_deg + command.yaw * motors.yaw_deg_per_frame + drift_deg[0], -limit, limit)),
        pitch_deg=float(
            np.clip(state.pitch_deg + command.pitch * motors.pitch_deg_per_frame + drift_deg[1], -limit, limit)
        ),
        roll_deg=_wrap_deg(state.roll_deg + (drift_deg[2] if len(drift_deg) > 2 else 0.0)),
    )


def _wrap_deg(angle: float) -> float:
    """An angle in [-180, 180)."""
    return float((angle + 180.0) % 360.0 - 180.0)
