"""Typed view of the ``runtime:`` section of params.yaml: the closed loop and the lab robot (the loop's
geometry requests follow ``labels.geometry``, the rule the labels use)."""

from __future__ import annotations

from pydantic import Field

from pipeline.config_base import Section


class HardwareParams(Section):
    """The lab robot (pipeline/runtime/hardware.py): the endoscope camera and the motor driver."""

    port: str = Field("/dev/ttyUSB0", min_length=1, description="the motor driver's serial port (or pyserial URL)")
    baudrate: int = Field(115200, gt=0)
    ack_timeout_s: float = Field(0.5, gt=0, description="a command line unanswered this long: emergency stop")
    max_command_hz: float = Field(20.0, gt=0, description="command lines per second at most; a faster one waits")
    camera: str = Field("0", min_length=1, description="OpenCV capture source: device index, video file or URL")
    frame_timeout_s: float = Field(1.0, gt=0, description="no new camera frame for this long: emergency stop")
    width: int = Field(320, ge=16, description="frames are resized to the policy's training resolution")
    height: int = Field(256, ge=16)
    fx: float = Field(112.03, gt=0, description="calibrated intrinsics at width x height, px")
    fy: float = Field(112.03, gt=0)
    cx: float = Field(159.5)
    cy: float = Field(127.5)


class RuntimeParams(Section):
    """The closed-loop runtime (pipeline/runtime/loop.py); decisions every ``labels.stride`` frames."""

    history: int = Field(4, ge=0, description="previous decision frames in each observation")
    max_decisions: int = Field(150, ge=1, description="an episode the policy has not ended stops here")
    max_invalid_outputs: int = Field(3, ge=1, description="malformed outputs in a row that end the episode")
    hardware: HardwareParams = HardwareParams()
