"""The raw layout of one lab recording: ``RAW_ROOT/<recording_id>/`` holding these files.

The simulator writes it (``write_command_log``), ingest reads it; both take the names from here.
"""

from __future__ import annotations

import csv
from pathlib import Path

from pipeline.rules.motor_command import motor_command
from schemas.records import RawFileKind
from schemas.vocab import MotionAction

VIDEO, COMMANDS, METADATA = "video.mp4", "commands.csv", "metadata.json"
RAW_FILES: dict[str, RawFileKind] = {
    VIDEO: RawFileKind.VIDEO,
    COMMANDS: RawFileKind.COMMANDS,
    METADATA: RawFileKind.METADATA,
}
COMMAND_COLUMNS = (
    "frame_index",
    "timestamp_s",
    "action",
    "motor_yaw",
    "motor_pitch",
    "motor_axial_a",
    "motor_axial_b",
)


def write_command_log(actions: list[MotionAction], fps: int, path: Path) -> None:
    """The per-frame command log: each frame's action and its canonical motor vector."""
    with open(path, "w", newline="") as handle:
        out = csv.writer(handle, lineterminator="\n")
        out.writerow(COMMAND_COLUMNS)
        for frame, action in enumerate(actions):
            out.writerow([frame, f"{frame / fps:.3f}", action.value, *motor_command(action)])
