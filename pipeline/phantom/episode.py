"""Simulate one whole recording: a phantom, the scripted teleoperator, every frame."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pipeline.config import Params, TextureShift
from pipeline.phantom.anatomy import START_MM, Anatomy, build_anatomy
from pipeline.phantom.camera import CameraModel, TipState
from pipeline.phantom.shifts import shifted_albedo
from pipeline.phantom.simulator import PhantomSimulator
from pipeline.phantom.teleop import EpisodeFailed, EpisodePlan, LoggedEvent, ScriptedTeleoperator
from pipeline.rules.motor_command import motor_command
from schemas.vocab import MotionAction, OpeningShape, Organ

MAX_ATTEMPTS = 6
_PHANTOM_STREAM, _ENTRANCE_STREAM = 0, 1  # sub-streams of a recording's seed


@dataclass(frozen=True)
class RecordingSpec:
    """What one simulated recording should contain; ``seed`` fixes everything else."""

    recording_id: str
    organ: Organ
    opening_shape: OpeningShape
    n_polyps: int
    n_ulcers: int
    seed: int


@dataclass(frozen=True)
class SimulatedEpisode:
    spec: RecordingSpec
    attempt: int
    anatomy: Anatomy
    camera: CameraModel
    plan: EpisodePlan
    rgb: np.ndarray  # (T, H, W, 3) uint8
    depth: np.ndarray  # (T, H, W) float32 mm, 0 = far lumen
    instances: np.ndarray  # (T, H, W) uint8
    actions: list[MotionAction]
    truth: list[dict]  # per-frame pose and contact ground truth
    events: list[LoggedEvent]


def simulate_episode(spec: RecordingSpec, params: Params) -> SimulatedEpisode:
    """Run the teleoperator until it stops; retry with the next operator draw if it cannot enter.

    The phantom and its entrance pose depend on ``spec.seed`` alone (the robot trials meet
    the same phantom from the same pose); an attempt redraws the operator and the tip's motion.
    """
    failure: Exception | None = None
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([spec.seed, 2 + attempt])
        try:
            return _run(spec, params, rng, attempt)
        except EpisodeFailed as exc:
            failure = exc
    raise RuntimeError(f"recording {spec.recording_id}: no valid episode in {MAX_ATTEMPTS} attempts: {failure}")


def build_phantom(spec: RecordingSpec, params: Params) -> Anatomy:
    """The phantom ``spec`` asks for; the same seed gives the same phantom."""
    rng = np.random.default_rng([spec.seed, _PHANTOM_STREAM])
    anatomy = build_anatomy(spec.organ, spec.opening_shape, spec.n_polyps, spec.n_ulcers, params.phantom, rng)
    shift = params.phantom.shift
    if isinstance(shift, TextureShift):
        anatomy = dataclasses.replace(anatomy, albedo=shifted_albedo(anatomy.albedo, shift, spec.seed))
    return anatomy


def entrance_pose(spec: RecordingSpec, params: Params) -> TipState:
    """The recording's entrance pose: bend and roll of the view drawn from ``phantom.tip``."""
    tip = params.phantom.tip
    rng = np.random.default_rng([spec.seed, _ENTRANCE_STREAM])
    bend = tip.entrance_bend_deg
    yaw, pitch = (float(v) for v in rng.uniform(-bend, bend, size=2))
    return TipState(START_MM, yaw, pitch, float(rng.uniform(-tip.entrance_roll_deg, tip.entrance_roll_deg)))


def phantom_simulator(
    spec: RecordingSpec, params: Params, motion_seed: int, start: TipState | None = None
) -> PhantomSimulator:
    """The phantom of ``spec`` with the tip at ``start`` (default: its entrance pose), seen
    through the sample's camera; ``motion_seed`` seeds the tip's drift and the sensor noise."""
    camera = CameraModel.from_fov(params.sample.width, params.sample.height, params.phantom.fov_deg)
    return PhantomSimulator(
        build_phantom(spec, params),
        camera,
        params.phantom,
        params.motors,
        start if start is not None else entrance_pose(spec, params),
        motion_seed,
    )


def _run(spec: RecordingSpec, params: Params, rng: np.random.Generator, attempt: int) -> SimulatedEpisode:
    sim = phantom_simulator(spec, params, motion_seed=int(rng.integers(2**31 - 1)))
    anatomy, camera = sim.anatomy, sim.scene.camera
    plan = EpisodePlan.draw(rng, params.sample, params.teleop)
    teleop = ScriptedTeleoperator(anatomy, plan, params.teleop, params.sample.max_frames)
    rgb, depth, instances, actions, truth = [], [], [], [], []
    while not teleop.done:
        obs = sim.observe(plan.haze(sim.frame_index))
        action = teleop.act(obs)
        rgb.append(obs.render.rgb)
        depth.append(obs.render.depth)
        instances.append(obs.render.instances)
        actions.append(action)
        truth.append(
            {
                "frame_index": obs.frame_index,
                "s_mm": obs.state.s_mm,
                "yaw_deg": obs.state.yaw_deg,
                "pitch_deg": obs.state.pitch_deg,
                "roll_deg": obs.state.roll_deg,
                "position_mm": obs.pose.position.tolist(),
                "rotation": obs.pose.rotation.ravel().tolist(),
                "wall_clearance_mm": obs.wall_clearance_mm,
                "polyp_clearance_mm": obs.polyp_clearance_mm,
                "wall_contact": obs.wall_contact,
                "polyp_contact": obs.polyp_contact,
                "haze": plan.haze(obs.frame_index),
                "phase": teleop.phase.name.lower(),
            }
        )
        sim.step(motor_command(action))
    return SimulatedEpisode(
        spec,
        attempt,
        anatomy,
        camera,
        plan,
        np.stack(rgb),
        np.stack(depth),
        np.stack(instances),
        actions,
        truth,
        teleop.events,
    )
