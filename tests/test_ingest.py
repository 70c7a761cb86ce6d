"""Ingest stage: valid recordings become tables; every kind of broken recording is named."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import ExecutorParams, Params, load_params
from pipeline.core.raw_checks import IngestError
from pipeline.stages.ingest import ingest
from schemas.records import FrameRecord, ManifestEntry, RecordingMetadata
from schemas.tables import read_records

REPO = Path(__file__).resolve().parents[1]
Writer = Callable[..., Path]  # the write_recording fixture
OUTPUTS = ("manifest.parquet", "recordings.parquet", "frames.parquet")


@pytest.fixture
def params() -> Params:
    loaded = load_params(REPO / "params.yaml")
    return loaded.model_copy(update={"executor": ExecutorParams(workers=1)})


def _snapshot(directory: Path) -> dict[str, bytes]:
    files = sorted(path for path in directory.rglob("*") if path.is_file())
    return {str(path.relative_to(directory)): path.read_bytes() for path in files}


def _edit_metadata(directory: Path, **changes: object) -> None:
    path = directory / "metadata.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def _edit_commands(directory: Path, edit: Callable[[list[str]], list[str]]) -> None:
    path = directory / "commands.csv"
    path.write_text("".join(edit(path.read_text().splitlines(keepends=True))))


def _corrupt_middle(directory: Path) -> None:
    path = directory / "video.mp4"
    data = bytearray(path.read_bytes())
    third = len(data) // 3
    data[third : 2 * third] = b"\xff" * third
    path.write_bytes(bytes(data))


def _truncate(directory: Path) -> None:
    path = directory / "video.mp4"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _unknown_action(lines: list[str]) -> list[str]:
    fields = lines[4].split(",")  # line 5 of the file: frame 3
    fields[2] = "jump"
    return [*lines[:4], ",".join(fields), *lines[5:]]


def test_valid_recordings_ingest(raw_root: Path, write_recording: Writer, params: Params, tmp_path: Path) -> None:
    write_recording("r01", organ="esophagus")
    write_recording("r00", frames=9)
    summary = ingest(raw_root, tmp_path / "out", params.ingest, ExecutorParams(workers=2))

    assert (summary.recordings, summary.frames) == (2, 21)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(OUTPUTS)
    manifest = read_records(tmp_path / "out" / "manifest.parquet", ManifestEntry)
    names = ("commands.csv", "metadata.json", "video.mp4")
    assert [(m.recording_id, m.path) for m in manifest] == [(r, f"{r}/{n}") for r in ("r00", "r01") for n in names]
    for entry in manifest:
        data = (raw_root / entry.path).read_bytes()
        assert entry.sha256 == hashlib.sha256(data).hexdigest()
        assert entry.size_bytes == len(data)
    assert summary.bytes_hashed == sum(entry.size_bytes for entry in manifest)
    recordings = read_records(tmp_path / "out" / "recordings.parquet", RecordingMetadata)
    assert [(r.recording_id, r.organ, r.frame_count) for r in recordings] == [
        ("r00", "colon", 9),
        ("r01", "esophagus", 12),
    ]
    frames = read_records(tmp_path / "out" / "frames.parquet", FrameRecord)
    assert [(f.recording_id, f.frame_index) for f in frames] == [("r00", i) for i in range(9)] + [
        ("r01", i) for i in range(12)
    ]


def test_outputs_byte_identical_on_rerun(
    raw_root: Path, write_recording: Writer, params: Params, tmp_path: Path
) -> None:
    write_recording("r00")
    write_recording("r01")
    ingest(raw_root, tmp_path / "out", params.ingest, params.executor)
    first = _snapshot(tmp_path / "out")
    ingest(raw_root, tmp_path / "out", params.ingest, params.executor)
    assert _snapshot(tmp_path / "out") == first


BROKEN = {
    "corrupt video": (_corrupt_middle, ["video.mp4): decoding stopped at frame", "of 12 frames decoded"]),
    "truncated video": (_truncate, ["video.mp4): cannot open the video", "0 frames decoded"]),
    "missing metadata": (lambda d: (d / "metadata.json").unlink(), ["metadata.json): missing metadata.json"]),
    "invalid metadata field": (
        lambda d: _edit_metadata(d, organ="stomach"),
        ["metadata.json): invalid metadata: field 'organ'", "'stomach'"],
    ),
    "metadata id differs": (
        lambda d: _edit_metadata(d, recording_id="r99"),
        ["metadata.json): field 'recording_id': 'r99' differs from the directory name"],
    ),
    "wrong fps": (None, ["video.mp4): container fps is 25, expected 20"]),
    "resolution mismatch": (
        lambda d: _edit_metadata(d, width=80),
        ["video.mp4): decoded resolution is 64x48, metadata says 80x48"],
    ),
    "missing frame": (
        lambda d: _edit_commands(d, lambda lines: lines[:6] + lines[7:]),
        [
            "commands.csv): line 7 (frame 6): frame_index is 6, expected 5 (frame 5 is missing",
            "11 frame rows, metadata.frame_count is 12",
        ],
    ),
    "unknown action": (
        lambda d: _edit_commands(d, _unknown_action),
        ["commands.csv): line 5 (frame 3): field 'action': Input should be", "'jump'"],
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_recording_fails_and_keeps_output(
    case: str, raw_root: Path, write_recording: Writer, params: Params, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    write_recording("r00")
    write_recording("r01")
    ingest(raw_root, out, params.ingest, params.executor)
    before = _snapshot(out)

    breaker, expected = BROKEN[case]
    if breaker is None:  # wrong fps: rewrite r01 with a 25 fps video
        for path in sorted((raw_root / "r01").iterdir()):
            path.unlink()
        (raw_root / "r01").rmdir()
        write_recording("r01", video_fps=25)
    else:
        breaker(raw_root / "r01")
    with pytest.raises(IngestError) as info:
        ingest(raw_root, out, params.ingest, params.executor)

    message = str(info.value)
    assert message.startswith("1 of 2 recordings are invalid:\n")
    for fragment in expected:
        assert fragment in message
    assert all(line.startswith(f"recording r01 ({raw_root / 'r01'}") for line in message.splitlines()[1:])
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "raw"]


def test_all_broken_recordings_reported_together(raw_root: Path, write_recording: Writer, params: Params) -> None:
    for rid in ("r00", "r01", "r02"):
        write_recording(rid)
    (raw_root / "r00" / "metadata.json").unlink()
    _truncate(raw_root / "r02")
    with pytest.raises(IngestError) as info:
        ingest(raw_root, raw_root.parent / "out", params.ingest, params.executor)
    lines = str(info.value).splitlines()
    assert lines[0] == "2 of 3 recordings are invalid:"
    assert lines[1].startswith("recording r00 (") and "missing metadata.json" in lines[1]
    assert any(line.startswith("recording r02 (") and "cannot open the video" in line for line in lines)
    assert not any("r01" in line for line in lines)
    assert not (raw_root.parent / "out").exists()


def test_empty_raw_root_is_an_error(raw_root: Path, params: Params) -> None:
    with pytest.raises(IngestError, match="no recording directories found"):
        ingest(raw_root, raw_root.parent / "out", params.ingest, params.executor)


def test_unexpected_file_in_recording(raw_root: Path, write_recording: Writer, params: Params) -> None:
    (write_recording("r00") / "notes.txt").write_text("x")
    with pytest.raises(IngestError, match=r"recording r00 \(.*notes.txt\): unexpected file"):
        ingest(raw_root, raw_root.parent / "out", params.ingest, params.executor)


def test_cli_ingest(raw_root: Path, write_recording: Writer, tmp_path: Path) -> None:
    write_recording("r00")
    args = ["ingest", "--raw", str(raw_root), "--out", str(tmp_path / "out")]
    args += ["--params", str(REPO / "params.yaml")]
    runner = CliRunner()

    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "ingested 1 recordings, 12 frames" in result.stdout

    (raw_root / "r00" / "metadata.json").unlink()
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    assert "error: 1 of 1 recordings are invalid:" in result.stderr
    assert "recording r00 (" in result.stderr and "missing metadata.json" in result.stderr
    assert "Traceback" not in result.output
