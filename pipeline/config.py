"""Typed view of params.yaml: every number a stage uses, validated once at load time."""
from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ExecutorParams(_Section):
    workers: int = Field(2, ge=1, description="local worker processes for per-recording work")


class SampleParams(_Section):
    recordings: int = Field(8, ge=1)
    max_frames: int = Field(520, ge=40, description="longer episodes are cut and terminated incomplete")
    width: int = Field(320, ge=64)
    height: int = Field(256, ge=64)
    fps: int = Field(20, ge=1)
    incomplete_fraction: float = Field(0.25, ge=0, le=1)
    recovery_probability: float = Field(0.5, ge=0, le=1)
    inspect_probability: float = Field(0.6, ge=0, le=1)
    distal_confirmation_probability: float = Field(0.75, ge=0, le=1)


class OrganParams(_Section):
    radius_mm: float = Field(gt=0)
    length_mm: float = Field(gt=0)
    curvature_deg_per_100mm: float = Field(ge=0)
    fold_depth: float = Field(ge=0, lt=1, description="haustral fold depth as a fraction of the radius")
    fold_period_mm: float = Field(ge=0)


class PhantomParams(_Section):
    fov_deg: float = Field(110.0, gt=10, lt=170)
    esophagus: OrganParams
    colon: OrganParams
    stenosis_radius_fraction: float = Field(0.32, gt=0.05, lt=0.9)
    stenosis_length_mm: float = Field(18.0, gt=0)
    polyp_radius_mm: tuple[float, float] = (2.2, 4.0)
    polyp_height_mm: tuple[float, float] = (2.0, 4.5)
    ulcer_radius_mm: tuple[float, float] = (2.5, 4.5)
    max_polyps: int = Field(2, ge=0, le=2)
    max_ulcers: int = Field(1, ge=0, le=1)
    light_falloff_eps_mm: float = Field(2.0, gt=0)
    specular_shininess: float = Field(40.0, gt=0)
    specular_strength: float = Field(0.55, ge=0)
    vignetting: float = Field(0.45, ge=0, le=1)
    noise_sigma: float = Field(0.012, ge=0)


class MotorParams(_Section):
    yaw_deg_per_frame: float = Field(0.9, gt=0)
    pitch_deg_per_frame: float = Field(0.9, gt=0)
    axial_mm_per_frame: float = Field(0.55, gt=0)
    bend_length_mm: float = Field(14.0, ge=0)
    max_bend_deg: float = Field(55.0, gt=0, lt=90)


class TeleopParams(_Section):
    hold_frames: int = Field(4, ge=1)
    tau_px: float = Field(28, gt=0)
    confirm_distance_mm: float = Field(70.0, gt=0)
    prepare_distance_mm: float = Field(30.0, gt=0)
    usable_view_frames: tuple[int, int] = (8, 20)
    settle_frames: int = Field(24, ge=1)
    stop_frames: int = Field(8, ge=1)
    wall_clearance_mm: float = Field(1.2, ge=0)


class IngestParams(_Section):
    fps: int = Field(20, ge=1, description="the frame rate every recording must have")


class LabelParams(_Section):
    tau_a: float = Field(40, gt=0, description="px, motion-action threshold (SPEC 3.7)")
    stride: int = Field(4, ge=1, description="decision stride in frames")


class Params(_Section):
    seed: int
    executor: ExecutorParams = ExecutorParams()
    sample: SampleParams = SampleParams()
    phantom: PhantomParams
    motors: MotorParams = MotorParams()
    teleop: TeleopParams = TeleopParams()
    ingest: IngestParams = IngestParams()
    labels: LabelParams = LabelParams()


class ParamsError(ValueError):
    """params.yaml is missing, unreadable or breaks a constraint."""


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml; errors name the file and the offending key."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsError(f"{path}: cannot read parameters: {exc}") from exc
    try:
        return Params.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise ParamsError(f"{path}: invalid parameters: {problems}") from exc
