"""The lab robot backend: the endoscope camera through OpenCV and the four-motor driver over a serial line.

Serial line protocol (ASCII lines ending in ``\\n``; 115200 baud 8N1 unless
``runtime.hardware.baudrate`` says otherwise). The host sends one line and waits for its
answer before the next::

    host -> driver                       driver -> host
    HELLO                                OK HELLO <firmware name and version>   (once, at connect)
    M <seq> <yaw> <pitch> <a> <b>        OK <seq>                               (a motor vector)
    ESTOP                                OK ESTOP                               (emergency stop)
    any line it cannot execute           ERR <seq or -> <message>

``<seq>`` numbers the ``M`` lines from 1. ``<yaw> <pitch> <a> <b>`` is the canonical motor
vector of :mod:`pipeline.rules.motor_command`, each -1, 0 or 1: positive yaw steers the tip
right, positive pitch up, (a, b) = (1, -1) advances and (-1, 1) withdraws through the two
counter-rotating axial motors; ``M <seq> 0 0 0 0`` holds. The driver runs a vector until the
next one. ``ESTOP`` switches every motor off and latches until the driver is power-cycled.

Host side: an ``ERR``, an answer that is not ``OK <seq>``, no answer within
``ack_timeout_s``, or a serial error is a fault (:class:`MotorDriverError`); the loop then
calls :meth:`MotorDriver.emergency_stop`, as it does for any other error and for a lost camera
frame (:class:`~pipeline.runtime.loop.FrameLost`, no new frame within ``frame_timeout_s``).
At most ``max_command_hz`` lines go out per second (a faster command waits; ``ESTOP`` never
does), and a vector equal to the last one sent is not repeated. The host holds the motors
while the policy decides, so a firmware watchdog that stops them after a silence is safe.
In the dry-run mode no port is opened: every line is logged as it would be sent and
answered ``OK``, so the camera, the policy and the geometry worker run for real.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import cv2
import numpy as np
import serial

from pipeline.rules.motor_command import MotorCommand
from pipeline.runtime.config import HardwareParams
from pipeline.runtime.loop import HOLD, FrameLost
from schemas.errors import EndoCausalError


class MotorDriverError(EndoCausalError, RuntimeError):
    """The motor driver answered with an error, wrongly, or not at all."""


class CameraError(EndoCausalError, RuntimeError):
    """The capture source cannot be opened."""


def command_line(seq: int, command: MotorCommand) -> str:
    """The ``M`` line of a motor vector."""
    return f"M {seq} {command.yaw} {command.pitch} {command.axial_a} {command.axial_b}"


class MotorDriver:
    """:class:`~pipeline.runtime.loop.Actuator` of the four-motor driver (``port`` None: dry run).

    ``transcript`` keeps every line sent and received, with the time since the driver opened.
    """

    def __init__(
        self,
        port: serial.SerialBase | None,
        ack_timeout_s: float,
        max_command_hz: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.port, self.ack_timeout_s = port, ack_timeout_s
        self.min_interval_s = 1.0 / max_command_hz
        self._clock, self._sleep = clock, sleep
        self._opened = clock()
        self._last_sent_at: float | None = None
        self._last: MotorCommand | None = None
        self._seq = 0
        self.transcript: list[str] = []
        self.halted: str | None = None  # the emergency stop's reason

    @classmethod
    def open(cls, params: HardwareParams, dry_run: bool) -> "MotorDriver":
        """The driver on ``params.port`` after the HELLO handshake, or a dry-run driver."""
        port = None
        if not dry_run:
            try:
                port = serial.serial_for_url(params.port, baudrate=params.baudrate, timeout=params.ack_timeout_s)
            except (serial.SerialException, ValueError) as exc:
                raise MotorDriverError(f"motor driver: cannot open {params.port}: {exc}") from exc
        driver = cls(port, params.ack_timeout_s, params.max_command_hz)
        try:
            driver.handshake()
        except BaseException:
            driver.close()
            raise
        return driver

    def handshake(self) -> str:
        """Send HELLO; the driver's name and version from its answer."""
        answer = self._exchange("HELLO")
        if not answer.startswith("OK HELLO"):
            raise MotorDriverError(f"motor driver: HELLO answered {answer!r}, expected 'OK HELLO <firmware>'")
        return answer.removeprefix("OK HELLO").strip()

    def execute(self, command: MotorCommand) -> None:
        """Send ``command`` unless it is the vector the motors already run."""
        if command == self._last:
            return
        if self.halted is not None:
            raise MotorDriverError(f"motor driver: emergency-stopped ({self.halted}); no command accepted")
        if self._last_sent_at is not None:
            wait = self._last_sent_at + self.min_interval_s - self._clock()
            if wait > 0:
                self._sleep(wait)
        self._seq += 1
        answer = self._exchange(command_line(self._seq, command))
        self._last_sent_at = self._clock()
        if answer != f"OK {self._seq}":
            raise MotorDriverError(f"motor driver: {command_line(self._seq, command)!r} answered {answer!r}")
        self._last = command

    def hold(self) -> None:
        self.execute(HOLD)

    def emergency_stop(self, reason: str) -> None:
        """Send ESTOP at once (best effort: a broken line cannot stop it) and refuse further commands."""
        self.halted = reason
        self._log(f"! emergency stop: {reason}")
        try:
            self._exchange("ESTOP")
        except (MotorDriverError, serial.SerialException, OSError) as exc:
            self._log(f"! ESTOP not acknowledged: {exc}")

    def close(self) -> None:
        """Hold the motors (unless emergency-stopped) and close the port."""
        try:
            if self.halted is None:
                self.hold()
        finally:
            if self.port is not None:
                self.port.close()

    def _exchange(self, line: str) -> str:
        """Send one line and return the driver's answer line."""
        self._log(f"> {line}")
        if self.port is None:
            answer = "OK HELLO dry-run" if line == "HELLO" else ("OK ESTOP" if line == "ESTOP" else f"OK {self._seq}")
            self._log(f"< {answer} (dry run)")
            return answer
        try:
            self.port.write((line + "\n").encode("ascii"))
            self.port.flush()
            raw = self.port.readline()
        except serial.SerialException as exc:
            raise MotorDriverError(f"motor driver: serial error on {line!r}: {exc}") from exc
        if not raw.endswith(b"\n"):
            raise MotorDriverError(f"motor driver: no answer to {line!r} within {self.ack_timeout_s} s")
        answer = raw.decode("ascii", errors="replace").strip()
        self._log(f"< {answer}")
        if answer.startswith("ERR"):
            raise MotorDriverError(f"motor driver: {line!r} failed: {answer}")
        return answer

    def _log(self, entry: str) -> None:
        self.transcript.append(f"{self._clock() - self._opened:9.3f} {entry}")


class HardwareCamera:
    """:class:`~pipeline.runtime.loop.Camera` of an OpenCV capture source, at most ``fps`` frames/s.

    A background thread grabs frames as they come (a video file is paced to ``fps``, like a
    live camera); :meth:`read` returns the newest frame not returned before, resized to
    ``width`` x ``height`` RGB, so frames that came in while the policy decided are skipped.
    No new frame within ``timeout_s``, or the end of the source, raises :class:`FrameLost`.
    """

    def __init__(self, source: str, width: int, height: int, fps: float, timeout_s: float):
        self.source, self.size, self.timeout_s = source, (width, height), timeout_s
        self._capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
        if not self._capture.isOpened():
            raise CameraError(f"camera: cannot open capture source {source!r}")
        self._period = 1.0 / fps
        self._new = threading.Condition()
        self._latest: np.ndarray | None = None
        self._count = 0  # frames grabbed
        self._returned = 0  # count at the last read
        self._ended = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab, name="camera", daemon=True)
        self._thread.start()

    def read(self) -> np.ndarray:
        with self._new:
            if not self._new.wait_for(lambda: self._count > self._returned or self._ended, self.timeout_s):
                raise FrameLost(f"camera {self.source!r}: no frame within {self.timeout_s} s")
            if self._count == self._returned:
                raise FrameLost(f"camera {self.source!r}: the source ended")
            self._returned, frame = self._count, self._latest
        if (frame.shape[1], frame.shape[0]) != self.size:
            frame = cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5 * self._period + 1.0)
        self._capture.release()

    def _grab(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            ok, frame = self._capture.read()
            with self._new:
                if not ok:
                    self._ended = True
                    self._new.notify_all()
                    return
                self._latest, self._count = frame, self._count + 1
                self._new.notify_all()
            next_at += self._period
            self._stop.wait(max(0.0, next_at - time.monotonic()))
