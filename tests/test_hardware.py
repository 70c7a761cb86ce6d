"""The lab robot backend against a pseudo-terminal motor-driver emulator and a video-file camera."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import load_params
from pipeline.core.video import write_video
from pipeline.rules.motor_command import MOTOR_COMMANDS, motor_command
from pipeline.runtime.hardware import HardwareCamera, MotorDriver, MotorDriverError, command_line
from pipeline.runtime.loop import FrameLost, run_episode
from schemas.vocab import MotionAction
from tests.motor_emulator import MotorEmulator
from tests.runtime_fixtures import SETTINGS, N, ScriptedPolicy, output, worker

A = MotionAction


@pytest.fixture
def emulator():
    emu = MotorEmulator()
    yield emu
    emu.close()


def _hardware(port: str = "/dev/null", **update):
    hw = load_params("params.yaml").runtime.hardware
    return hw.model_copy(update={"port": port, "ack_timeout_s": 0.3, "max_command_hz": 100.0, **update})


def _video(tmp_path: Path, frames: int, size=(40, 32)) -> Path:
    w, h = size
    video = np.stack([np.full((h, w, 3), 10 + 20 * (i % 10), np.uint8) for i in range(frames)])
    path = tmp_path / "camera.mp4"
    write_video(video, 20, path)
    return path


def test_the_line_protocol_sends_the_canonical_vectors(emulator):
    driver = MotorDriver.open(_hardware(emulator.port), dry_run=False)
    for action in MOTOR_COMMANDS:
        driver.execute(motor_command(action))
        driver.execute(motor_command(action))  # the vector the motors already run: not resent
    driver.close()
    expected = ["HELLO"] + [command_line(i + 1, c) for i, c in enumerate(MOTOR_COMMANDS.values())]
    assert emulator.lines == expected
    assert emulator.lines[9] == "M 9 0 0 1 -1", "forward: the axial motors counter-rotate"


def test_the_command_rate_is_limited(emulator):
    driver = MotorDriver.open(_hardware(emulator.port, max_command_hz=25.0), dry_run=False)
    for action in (A.LEFT, A.RIGHT, A.UP, A.DOWN):
        driver.execute(motor_command(action))
    times = [t for t, line in emulator.received if line.startswith("M")]
    assert min(np.diff(times)) >= 0.035, "at most 25 lines per second"
    driver.close()


@pytest.mark.parametrize("fault", ["err", "silent"])
def test_a_driver_fault_raises_and_the_emergency_stop_latches(fault):
    emu = MotorEmulator(**{f"{fault}_at_seq": 2})
    try:
        driver = MotorDriver.open(_hardware(emu.port), dry_run=False)
        driver.execute(motor_command(A.FORWARD))
        with pytest.raises(MotorDriverError, match="stalled" if fault == "err" else "no answer"):
            driver.execute(motor_command(A.LEFT))
        driver.emergency_stop("fault")
        with pytest.raises(MotorDriverError, match="emergency-stopped"):
            driver.execute(motor_command(A.RIGHT))
        driver.close()
        assert emu.lines[-1] == "ESTOP" and emu.estopped
    finally:
        emu.close()


def test_an_absent_port_is_a_clear_error():
    with pytest.raises(MotorDriverError, match="cannot open /dev/no-such-tty"):
        MotorDriver.open(_hardware("/dev/no-such-tty"), dry_run=False)


def test_dry_run_logs_every_line_and_opens_no_port():
    driver = MotorDriver.open(_hardware("/dev/no-such-tty"), dry_run=True)
    driver.execute(motor_command(A.UP_LEFT))
    driver.emergency_stop("operator")
    assert [entry.split(maxsplit=1)[1] for entry in driver.transcript] == [
        "> HELLO",
        "< OK HELLO dry-run (dry run)",
        "> M 1 -1 1 0 0",
        "< OK 1 (dry run)",
        "! emergency stop: operator",
        "> ESTOP",
        "< OK ESTOP (dry run)",
    ]


def test_the_camera_gives_frames_then_frame_lost(tmp_path):
    camera = HardwareCamera(str(_video(tmp_path, 6)), 48, 40, fps=200.0, timeout_s=1.0)
    frames = []
    with pytest.raises(FrameLost, match="ended"):
        while True:
            frames.append(camera.read())
    camera.close()
    assert 1 <= len(frames) <= 6 and frames[0].shape == (40, 48, 3) and frames[0].dtype == np.uint8


def test_a_missing_camera_source_is_a_clear_error(tmp_path):
    from pipeline.runtime.hardware import CameraError

    with pytest.raises(CameraError, match="cannot open"):
        HardwareCamera(str(tmp_path / "none.mp4"), 48, 40, fps=20.0, timeout_s=0.5)


def test_the_loop_on_the_hardware_backend_stops_on_a_lost_frame(tmp_path, emulator):
    camera = HardwareCamera(str(_video(tmp_path, 11)), 48, 40, fps=40.0, timeout_s=1.0)
    driver = MotorDriver.open(_hardware(emulator.port), dry_run=False)
    policy = ScriptedPolicy([output(N.EXPLORE_LUMEN, A.FORWARD), output(N.EXPLORE_LUMEN, A.LEFT)])
    with pytest.raises(FrameLost):
        run_episode(camera, driver, policy, worker(wait_decisions=None), SETTINGS)
    camera.close()
    driver.close()
    lines = emulator.lines
    assert lines[:3] == ["HELLO", "M 1 0 0 0 0", "M 2 0 0 1 -1"], "hold while deciding, then forward"
    assert lines[-1] == "ESTOP" and driver.halted.startswith("FrameLost")


def test_hardware_run_writes_its_log_in_dry_run(tmp_path, monkeypatch):
    import pipeline.stages.robot_trial as robot_trial

    texts = [output(N.EXPLORE_LUMEN, A.RIGHT), output(N.COMPLETED, A.STOP)]
    monkeypatch.setattr(robot_trial, "_stenovla", lambda checkpoint, params: ScriptedPolicy(texts))
    params = load_params("params.yaml")
    hw = _hardware(camera=str(_video(tmp_path, 40)), width=48, height=40)
    params = params.model_copy(update={"runtime": params.runtime.model_copy(update={"hardware": hw})})
    spec = robot_trial.PolicySpec(robot_trial.PolicyName.STENOVLA, tmp_path)
    log = robot_trial.hardware_run(spec, tmp_path / "run", params, dry_run=True)
    assert log["end"] == "completed" and [d["executed_action"] for d in log["decisions"]] == ["right", "stop"]
    written = json.loads((tmp_path / "run" / "run.json").read_text())
    assert written["emergency_stop"] is None and "> M 2 1 0 0 0" in " ".join(written["transcript"])
    assert (tmp_path / "run" / "run.mp4").stat().st_size > 0
