"""The canonical motor-command mapping (SPEC §4, Hardware).

Four motors give three degrees of freedom: motor 0 steers yaw (left-right), motor 1
steers pitch (up-down), motors 2 and 3 rotate against each other to translate the
endoscope axially. Each discrete action maps to one canonical command vector
``(yaw, pitch, axial_a, axial_b)`` with entries in {-1, 0, 1}. Positive yaw turns the tip
to the right (image +x), positive pitch turns it up (image -y). The simulator and the
real robot both execute exactly these vectors.
"""

from __future__ import annotations

from typing import NamedTuple

from schemas.vocab import MotionAction


class MotorCommand(NamedTuple):
    yaw: int
    pitch: int
    axial_a: int
    axial_b: int

    @property
    def axial(self) -> float:
        """Net axial drive in [-1, 1]: the two counter-rotating motors' mean."""
        return (self.axial_a - self.axial_b) / 2


_A = MotionAction
MOTOR_COMMANDS: dict[MotionAction, MotorCommand] = {
    _A.UP: MotorCommand(0, 1, 0, 0),
    _A.DOWN: MotorCommand(0, -1, 0, 0),
    _A.LEFT: MotorCommand(-1, 0, 0, 0),
    _A.RIGHT: MotorCommand(1, 0, 0, 0),
    _A.UP_LEFT: MotorCommand(-1, 1, 0, 0),
    _A.UP_RIGHT: MotorCommand(1, 1, 0, 0),
    _A.DOWN_LEFT: MotorCommand(-1, -1, 0, 0),
    _A.DOWN_RIGHT: MotorCommand(1, -1, 0, 0),
    _A.FORWARD: MotorCommand(0, 0, 1, -1),
    _A.BACKWARD: MotorCommand(0, 0, -1, 1),
    _A.STOP: MotorCommand(0, 0, 0, 0),
}


def motor_command(action: MotionAction | str) -> MotorCommand:
    """The canonical motor-command vector of a discrete motion action."""
    return MOTOR_COMMANDS[MotionAction(action)]
