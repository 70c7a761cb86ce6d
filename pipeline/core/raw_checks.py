"""Checks of one raw recording (SPEC §3.1): layout, metadata schema, video, command log, hashes.

A recording is a directory ``RAW_ROOT/<recording_id>/`` holding ``video.mp4``,
``commands.csv`` (one teleoperation command per frame) and ``metadata.json`` (a
``RecordingMetadata``). Used by the ingest stage and by the audit's raw-file checks.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from pipeline.core.raw_layout import COMMAND_COLUMNS, COMMANDS, METADATA, RAW_FILES, VIDEO
from pipeline.rules.motor_command import motor_command
from schemas.atomic import sha256_file
from schemas.errors import EndoCausalError
from schemas.records import FrameRecord, ManifestEntry, RecordingMetadata

_MAX_ROW_PROBLEMS = 5
_FPS_TOLERANCE = 1e-3


class IngestError(EndoCausalError, ValueError):
    """Raw recordings are invalid; one line per problem, ``recording <id> (<path>): <what>``."""


@dataclass
class RecordingCheck:
    """What checking one recording found: its records when valid, else its problems."""

    recording_id: str
    metadata: RecordingMetadata | None = None
    frames: list[FrameRecord] = field(default_factory=list)
    manifest: list[ManifestEntry] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def report(self, path: Path, problems: list[str]) -> None:
        self.problems += [f"recording {self.recording_id} ({path}): {problem}" for problem in problems]


@dataclass(frozen=True)
class VideoProbe:
    """What decoding a video frame by frame found."""

    opened: bool
    fps: float = 0.0
    declared_frames: int = 0
    decoded_frames: int = 0
    size: tuple[int, int] | None = None  # (width, height) of frame 0
    odd_size_frame: tuple[int, tuple[int, int]] | None = None  # first frame of another size


def discover_recordings(raw_root: Path) -> list[Path]:
    """The recording directories under ``raw_root``, sorted by name; hidden entries are skipped."""
    if not raw_root.is_dir():
        raise IngestError(f"{raw_root}: raw root is not a directory")
    entries = sorted(entry for entry in raw_root.iterdir() if not entry.name.startswith("."))
    strays = [entry for entry in entries if not entry.is_dir()]
    if strays:
        problem = "unexpected file in the raw root (recordings are directories)"
        raise IngestError("\n".join(f"{entry}: {problem}" for entry in strays))
    if not entries:
        raise IngestError(f"{raw_root}: no recording directories found")
    return entries


def check_recording(directory: Path, expected_fps: int) -> RecordingCheck:
    """Check one recording directory completely; never raises for a broken recording."""
    result = RecordingCheck(directory.name)
    for entry in sorted(directory.iterdir()):
        if entry.name not in RAW_FILES:
            result.report(entry, [f"unexpected file; a recording holds only {', '.join(RAW_FILES)}"])
    metadata_path, video_path, commands_path = (directory / name for name in (METADATA, VIDEO, COMMANDS))
    metadata, problems = load_metadata(metadata_path, directory.name)
    if metadata is not None and metadata.fps != expected_fps:
        problems.append(f"metadata.fps is {metadata.fps}, expected {expected_fps} (params ingest.fps)")
    result.report(metadata_path, problems)
    result.report(video_path, video_problems(video_path, metadata, expected_fps))
    frame_count = metadata.frame_count if metadata else None
    frames, problems = load_commands(commands_path, directory.name, frame_count)
    result.report(commands_path, problems)
    if not result.problems:
        result.metadata, result.frames = metadata, frames
        result.manifest = [_manifest_entry(directory / name, directory.name) for name in RAW_FILES]
    return result


def load_metadata(path: Path, recording_id: str) -> tuple[RecordingMetadata | None, list[str]]:
    """Parse ``metadata.json``; the id must equal the directory name."""
    if not path.is_file():
        return None, [f"missing {METADATA}"]
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        metadata = RecordingMetadata.model_validate(raw)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, [f"not readable JSON: {exc}"]
    except ValidationError as exc:
        return None, [_field_problem("invalid metadata", error) for error in exc.errors(include_url=False)]
    if metadata.recording_id != recording_id:
        return metadata, [f"field 'recording_id': '{metadata.recording_id}' differs from the directory name"]
    return metadata, []


def probe_video(path: Path) -> VideoProbe:
    """Decode ``path`` frame by frame (never holding more than one frame) and report what it found."""
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not capture.isOpened():
            return VideoProbe(opened=False)
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        declared = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        decoded, size, odd = 0, None, None
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frame_size = (int(frame.shape[1]), int(frame.shape[0]))
            if size is None:
                size = frame_size
            elif odd is None and frame_size != size:
                odd = (decoded, frame_size)
            decoded += 1
        return VideoProbe(True, fps, declared, decoded, size, odd)
    finally:
        capture.release()


def video_problems(path: Path, metadata: RecordingMetadata | None, expected_fps: int) -> list[str]:
    """Compare a decoded video with its metadata and the configured frame rate."""
    if not path.is_file():
        return [f"missing {VIDEO}"]
    probe = probe_video(path)
    if not probe.opened:
        return ["cannot open the video (truncated or not mp4): 0 frames decoded, stopped at frame 0"]
    problems = []
    if abs(probe.fps - expected_fps) > _FPS_TOLERANCE:
        problems.append(f"container fps is {probe.fps:g}, expected {expected_fps} (params ingest.fps)")
    if probe.decoded_frames < probe.declared_frames or probe.decoded_frames == 0:
        problems.append(
            f"decoding stopped at frame {probe.decoded_frames}: {probe.decoded_frames} of "
            f"{probe.declared_frames} frames decoded (corrupt or truncated video)"
        )
    if probe.odd_size_frame is not None:
        index, (width, height) = probe.odd_size_frame
        problems.append(f"frame {index} is {width}x{height}, frame 0 is {probe.size[0]}x{probe.size[1]}")
    if metadata is not None:
        if probe.decoded_frames != metadata.frame_count:
            problems.append(f"{probe.decoded_frames} frames decoded, metadata.frame_count is {metadata.frame_count}")
        if probe.size is not None and probe.size != (metadata.width, metadata.height):
            problems.append(
                f"decoded resolution is {probe.size[0]}x{probe.size[1]}, "
                f"metadata says {metadata.width}x{metadata.height}"
            )
    return problems


def load_commands(path: Path, recording_id: str, frame_count: int | None) -> tuple[list[FrameRecord], list[str]]:
    """Parse ``commands.csv``: one valid FrameRecord per frame, frame_index 0..N-1 in order."""
    if not path.is_file():
        return [], [f"missing {COMMANDS}"]
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            header = next(reader, [])
            if tuple(header) != COMMAND_COLUMNS:
                return [], [f"header is {','.join(header)!r}, expected {','.join(COMMAND_COLUMNS)!r}"]
            parsed = [_parse_command(row, line, recording_id) for line, row in enumerate(reader, start=2)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        return [], [f"not readable CSV: {exc}"]
    problems = [item for item in parsed if isinstance(item, str)]
    frames = [item for item in parsed if isinstance(item, FrameRecord)]
    if not problems:
        problems = _sequence_problems(frames, frame_count)
    if len(problems) > _MAX_ROW_PROBLEMS:
        more = len(problems) - _MAX_ROW_PROBLEMS
        problems = [*problems[:_MAX_ROW_PROBLEMS], f"... and {more} more problems"]
    return frames, problems


def _parse_command(row: list[str], line: int, recording_id: str) -> FrameRecord | str:
    """One CSV row as a FrameRecord whose motors match its action, or the problem."""
    where = f"line {line} (frame {row[0] if row else '?'})"
    if len(row) != len(COMMAND_COLUMNS):
        return f"{where}: {len(row)} values, expected {len(COMMAND_COLUMNS)}"
    try:
        record = FrameRecord.model_validate({"recording_id": recording_id, **dict(zip(COMMAND_COLUMNS, row))})
    except ValidationError as exc:
        return "; ".join(_field_problem(where, error) for error in exc.errors(include_url=False))
    motors = (record.motor_yaw, record.motor_pitch, record.motor_axial_a, record.motor_axial_b)
    canonical = tuple(motor_command(record.action))
    if motors != canonical:
        return f"{where}: motors {motors} differ from the canonical command {canonical} of '{record.action}'"
    return record


def _sequence_problems(frames: list[FrameRecord], frame_count: int | None) -> list[str]:
    """Frame indices must run 0..N-1 with rising timestamps, N = metadata.frame_count."""
    problems = []
    for position, record in enumerate(frames):
        if record.frame_index != position:
            problems.append(
                f"line {position + 2} (frame {record.frame_index}): frame_index is {record.frame_index}, "
                f"expected {position} (frame {position} is missing, duplicated or out of order)"
            )
            break
    for position in range(1, len(frames)):
        previous, record = frames[position - 1], frames[position]
        if record.timestamp_s <= previous.timestamp_s:
            problems.append(
                f"line {position + 2} (frame {record.frame_index}): timestamp_s {record.timestamp_s} "
                f"is not after the previous frame's {previous.timestamp_s}"
            )
    if frame_count is not None and len(frames) != frame_count:
        problems.append(f"{len(frames)} frame rows, metadata.frame_count is {frame_count}")
    return problems


def _field_problem(where: str, error: ErrorDetails) -> str:
    field_path = ".".join(str(part) for part in error["loc"])
    if not field_path:
        return f"{where}: {error['msg']}"
    return f"{where}: field '{field_path}': {error['msg']} (got {error['input']!r})"


def _manifest_entry(path: Path, recording_id: str) -> ManifestEntry:
    return ManifestEntry(
        recording_id=recording_id,
        path=f"{recording_id}/{path.name}",
        kind=RAW_FILES[path.name],
        size_bytes=path.stat().st_size,
        sha256=sha256_file(path),
    )
