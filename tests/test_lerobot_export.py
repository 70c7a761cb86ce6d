"""The LeRobot v3.0 export of a tiny assembled dataset."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.config import LeRobotParams
from pipeline.rules.motor_command import motor_command
from pipeline.rules.output_format import parse_output
from pipeline.stages.export_lerobot import VIDEO_KEY, LeRobotExportError, export_lerobot
from schemas.split import SplitDecision
from schemas.tables import read_records
from tests.test_assemble import built

__all__ = ["built"]


@pytest.fixture(scope="module")
def exported(built, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "lerobot"
    export_lerobot(built / "data/endocausal", out, LeRobotParams(episodes_per_file=1), fps=20, stride=4)
    return out


def _read_video(path) -> list[np.ndarray]:
    capture, frames = cv2.VideoCapture(str(path)), []
    while (ok := capture.read())[0]:
        frames.append(cv2.cvtColor(ok[1], cv2.COLOR_BGR2RGB))
    capture.release()
    return frames


def test_layout_and_index_ranges_agree(built, exported):
    info = json.loads((exported / "meta/info.json").read_text())
    episodes = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    decisions = read_records(built / "data/endocausal/tables/decisions.parquet", SplitDecision)
    originals = {d.episode_id for d in decisions if d.variant == "original"}
    assert info["codebase_version"] == "v3.0" and info["fps"] == 5
    assert info["total_episodes"] == len(originals) == len(episodes)
    assert info["total_frames"] == sum(e["length"] for e in episodes)
    assert [e["episode_index"] for e in episodes] == list(range(len(episodes)))
    assert all(a["dataset_to_index"] == b["dataset_from_index"] for a, b in zip(episodes, episodes[1:]))
    for split, span in info["splits"].items():
        start, stop = map(int, span.split(":"))
        assert {e["endocausal.split"] for e in episodes[start:stop]} == {split}
    tasks = pd.read_parquet(exported / "meta/tasks.parquet")
    assert int(tasks.loc[episodes[0]["tasks"][0]].task_index) == 0
    for episode in episodes:
        where = {"chunk_index": episode["data/chunk_index"], "file_index": episode["data/file_index"]}
        rows = pq.read_table(exported / info["data_path"].format(**where)).to_pandas()
        rows = rows[rows.episode_index == episode["episode_index"]]
        assert list(rows["index"]) == list(range(episode["dataset_from_index"], episode["dataset_to_index"]))
        assert list(rows.frame_index) == list(range(episode["length"]))
        assert set(rows.columns) == set(info["features"]) - {VIDEO_KEY}


def test_rows_carry_the_labels_and_the_motor_command(built, exported):
    decisions = {
        (d.episode_id, d.step): d
        for d in read_records(built / "data/endocausal/tables/decisions.parquet", SplitDecision)
        if not d.is_transition
    }
    rows = pd.concat(pd.read_parquet(p) for p in sorted(exported.glob("data/chunk-*/file-*.parquet")))
    assert len(rows) == sum(d.variant == "original" for d in decisions.values())
    for _, row in rows.iterrows():
        d = decisions[row["endocausal.episode_id"], row["endocausal.step"]]
        assert list(row["action"]) == list(motor_command(d.motion_action))
        parsed = parse_output(row["endocausal.target_text"])
        assert parsed.valid and parsed.motion_action is d.motion_action and parsed.reasoning == d.reasoning
        assert row["endocausal.source_frame_index"] == d.frame_index


def test_video_frames_match_the_stored_frames(built, exported):
    info = json.loads((exported / "meta/info.json").read_text())
    episode = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()[0]
    video = exported / info["video_path"].format(video_key=VIDEO_KEY, chunk_index=0, file_index=0)
    frames = _read_video(video)
    assert len(frames) == episode["length"]
    rows = pq.read_table(exported / "data/chunk-000/file-000.parquet").to_pandas()
    root = built / "data/endocausal"
    index = pq.read_table(root / "tables/frames_index.parquet").to_pandas()
    recording = rows["endocausal.recording_id"].iloc[0]
    stored = np.load(root / f"frames/{recording}.npy")
    for frame, source in zip(frames, rows["endocausal.source_frame_index"]):
        row = index[(index.recording_id == recording) & (index.frame_index == source)].row.item()
        assert np.abs(frame.astype(int) - stored[row]).mean() < 6  # mp4v is lossy: close, not equal


def test_export_is_byte_identical_and_fails_cleanly(built, exported, tmp_path):
    again = tmp_path / "again"
    export_lerobot(built / "data/endocausal", again, LeRobotParams(episodes_per_file=1), fps=20, stride=4)
    for path in sorted(p for p in exported.rglob("*") if p.is_file()):
        assert (again / path.relative_to(exported)).read_bytes() == path.read_bytes(), path
    with pytest.raises(FileNotFoundError):
        export_lerobot(tmp_path / "missing", tmp_path / "out", LeRobotParams(), fps=20, stride=4)
    assert not (tmp_path / "out").exists()


def test_augmented_variants_are_exported_on_request(built, tmp_path):
    info = export_lerobot(
        built / "data/endocausal", tmp_path / "aug", LeRobotParams(include_augmented=True), fps=20, stride=4
    )
    decisions = read_records(built / "data/endocausal/tables/decisions.parquet", SplitDecision)
    assert info["total_episodes"] == len({d.episode_id for d in decisions})
    assert info["total_frames"] == sum(not d.is_transition for d in decisions)


def test_an_unknown_frame_names_the_episode(built, tmp_path):
    root = tmp_path / "endocausal"
    shutil.copytree(built / "data/endocausal", root)
    stride = next(d for d in read_records(root / "tables/decisions.parquet", SplitDecision) if not d.is_transition)
    index = pq.read_table(root / "tables/frames_index.parquet").to_pylist()
    kept = [r for r in index if (r["recording_id"], r["frame_index"]) != (stride.recording_id, stride.frame_index)]
    pq.write_table(
        pa.Table.from_pylist(kept, schema=pq.read_schema(root / "tables/frames_index.parquet")),
        root / "tables/frames_index.parquet",
    )
    with pytest.raises(LeRobotExportError, match=r"episode .* step"):
        export_lerobot(root, tmp_path / "out", LeRobotParams(), fps=20, stride=4)
    assert not (tmp_path / "out").exists()
