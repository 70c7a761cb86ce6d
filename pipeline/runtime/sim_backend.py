"""The simulator backend of the closed loop: the phantom as :class:`~pipeline.runtime.loop.Camera`
and :class:`~pipeline.runtime.loop.Actuator`, with the ground truth the trial is judged on.

Each :meth:`SimCamera.read` renders the current frame and records its :class:`FrameTruth`;
each :meth:`SimActuator.execute` advances the phantom by one frame of the canonical motor
command. Deciding takes no simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.phantom.simulator import PhantomSimulator, SimulatorView
from pipeline.rules.motor_command import MotorCommand


@dataclass(frozen=True)
class FrameTruth:
    """What the simulator knows about one frame (never shown to a learned policy)."""

    frame_index: int
    s_mm: float  # insertion depth along the centreline
    pixels: dict[int, int]  # visible pixels per instance id (pipeline.phantom.render.instance_table)
    wall_clearance_mm: float
    wall_contact: bool
    polyp_contact: bool


class SimCamera:
    """Renders the phantom's current frame; ``current`` is its full :class:`SimulatorView`."""

    def __init__(self, sim: PhantomSimulator):
        self.sim = sim
        self.current: SimulatorView | None = None
        self.truth: list[FrameTruth] = []

    def read(self) -> np.ndarray:
        obs = self.sim.observe()
        self.current = obs
        counts = np.bincount(obs.render.instances.ravel())
        self.truth.append(
            FrameTruth(
                obs.frame_index,
                obs.state.s_mm,
                {int(i): int(n) for i, n in enumerate(counts) if n and i},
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
