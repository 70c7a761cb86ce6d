"""The simulator backend of the closed loop: the phantom as :class:`~pipeline.runtime.loop.Camera`
and :class:`~pipeline.runtime.loop.Actuator`, with the ground truth the trial is judged on.

Each :meth:`SimCamera.read` renders the current frame and records its :class:`FrameTruth`;
each :meth:`SimActuator.execute` advances the phantom by one frame of the canonical motor
command. Deciding takes no simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotator.masks import mask_polygon
from pipeline.core.hulls import convex_hulls
from pipeline.phantom.render import InstanceInfo, instance_table
from pipeline.phantom.simulator import PhantomSimulator, SimulatorView
from pipeline.rules.motor_command import MotorCommand
from schemas.records import Hull, InstanceAnnotation

SOURCE = "phantom-groundtruth"


def ground_truth_hulls(
    instances: np.ndarray, table: tuple[InstanceInfo, ...], recording_id: str, frame_index: int
) -> list[Hull]:
    """The hulls an annotator's masks of this frame would give, sorted by annotation id."""
    annotations = []
    for info in table:
        mask = instances == info.instance_id
        polygon = mask_polygon(mask) if mask.any() else None
        if polygon is not None:
            annotations.append(
                InstanceAnnotation(
                    annotation_id=f"{recording_id}-{frame_index:06d}-{info.instance_id}",
                    recording_id=recording_id,
                    frame_index=frame_index,
                    instance_class=info.instance_class,
                    track_id=info.instance_id,
                    polygon=polygon.tolist(),
                    source=SOURCE,
                )
            )
    return sorted(convex_hulls(annotations), key=lambda h: h.annotation_id)


@dataclass(frozen=True)
class FrameTruth:
    """What the simulator knows about one frame (never shown to a learned policy)."""

    frame_index: int
    s_mm: float  # insertion depth along the centreline
    pixels: dict[int, int]  # visible pixels per instance id (pipeline.phantom.render.instance_table)
    hull_areas: dict[int, float] | None  # on decision frames: each visible instance's hull area, px (SPEC 3.13)
    wall_clearance_mm: float
    wall_contact: bool
    polyp_contact: bool


class SimCamera:
    """Renders the phantom's current frame; ``current`` is its full :class:`SimulatorView`. On
    every ``stride``-th frame (the decisions') the truth also holds the instances' hulls' areas."""

    def __init__(self, sim: PhantomSimulator, stride: int):
        self.sim, self.stride = sim, stride
        self._table = instance_table(sim.anatomy)
        self.current: SimulatorView | None = None
        self.truth: list[FrameTruth] = []

    def read(self) -> np.ndarray:
        obs = self.sim.observe()
        self.current = obs
        counts = np.bincount(obs.render.instances.ravel())
        areas = None
        if obs.frame_index % self.stride == 0:
            hulls = ground_truth_hulls(obs.render.instances, self._table, "truth", obs.frame_index)
            areas = {h.track_id: h.area for h in hulls}
        self.truth.append(
            FrameTruth(
                obs.frame_index,
                obs.state.s_mm,
                {int(i): int(n) for i, n in enumerate(counts) if n and i},
                areas,
                obs.wall_clearance_mm,
                obs.wall_contact,
                obs.polyp_contact,
            )
        )
        return obs.render.rgb


class SimActuator:
    """Executes motor commands on the phantom, one frame each; an emergency stop is recorded."""

    def __init__(self, sim: PhantomSimulator):
        self.sim = sim
        self.emergency: str | None = None

    def execute(self, command: MotorCommand) -> None:
        self.sim.step(command)

    def hold(self) -> None:
        """Nothing to do: no simulated time passes while the policy decides."""

    def emergency_stop(self, reason: str) -> None:
        self.emergency = reason
