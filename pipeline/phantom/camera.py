"""The endoscope: a pinhole camera at the tip of a 3-DoF bending section.

The tip state is (s, yaw, pitch): insertion depth along the lumen centreline and the
bending angles relative to the lumen's local frame. Motor commands (the canonical
mapping of ``pipeline.rules.motor_command``) change that state; ``tip_pose`` turns it into
a camera pose. Camera axes: x right, y down, z forward (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pipeline.config import MotorParams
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


def tip_pose(state: TipState, anatomy: Anatomy, motors: MotorParams) -> Pose:
    """Camera pose of a tip state; the bent tip moves sideways, never into the wall."""
    centre, t, n, b = anatomy.frame_at(state.s_mm)
    lateral = (
        0.5
        * motors.bend_length_mm
        * np.array([np.sin(np.deg2rad(state.yaw_deg)), -np.sin(np.deg2rad(state.pitch_deg))])
    )
    rho = float(np.hypot(*lateral))
    if rho > 0:
        wall = float(anatomy.radius_at(state.s_mm, np.arctan2(lateral[1], lateral[0])))
        limit = max(wall - MIN_WALL_GAP_MM, 0.0)
        if rho > limit:
            lateral = lateral * (limit / rho)
    local = np.stack([n, b, t], axis=1)
    return Pose(
        centre + lateral[0] * n + lateral[1] * b, local @ _bend_rotation(state.yaw_deg, state.pitch_deg), lateral
    )


def apply_motor_command(state: TipState, command: MotorCommand, anatomy: Anatomy, motors: MotorParams) -> TipState:
    """The tip state one frame after executing a canonical motor command."""
    limit = motors.max_bend_deg
    return TipState(
        s_mm=float(np.clip(state.s_mm + command.axial * motors.axial_mm_per_frame, 1.0, anatomy.length_mm - 20.0)),
        yaw_deg=float(np.clip(state.yaw_deg + command.yaw * motors.yaw_deg_per_frame, -limit, limit)),
        pitch_deg=float(np.clip(state.pitch_deg + command.pitch * motors.pitch_deg_per_frame, -limit, limit)),
    )
