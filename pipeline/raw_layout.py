"""The raw layout of one lab recording: ``RAW_ROOT/<recording_id>/`` holding these files.

The simulator writes it, ingest reads it; both take the names from here.
"""

from __future__ import annotations

from schemas.records import RawFileKind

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
