"""LeRobot's own ``LeRobotDataset`` reads our LeRobot v3.0 export (slow; needs ``make lerobot-env``).

A tiny assembled dataset, written here in a second (three recordings, one per split, so the
export reorders them and ``splits`` has three ranges; tests/test_lerobot_export.py's DVC-built
dataset takes minutes and has one split), is exported with ``export_lerobot`` and
read by tests/lerobot_read.py with the Python of ``.venv-lerobot``: items, a history window
(``delta_timestamps``) and a DataLoader batch of one split. The test compares what LeRobot
returns with the stored frames and with the export's own tables.
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline.config import LeRobotParams
from pipeline.core.dataset_layout import DatasetLayout, frame_locations
from pipeline.core.video import iter_video_frames
from pipeline.stages.export_lerobot import EPISODES_PATH, VIDEO_KEY, export_lerobot
from schemas.augment import AugmentVariant
from schemas.dataset import FrameLocation
from schemas.split import SplitDecision
from schemas.tables import write_table
from schemas.vocab import MotionAction
from tests.test_assemble import _decision

TESTS = Path(__file__).resolve().parent
LEROBOT_PYTHON = TESTS.parent / ".venv-lerobot" / "bin" / "python"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not LEROBOT_PYTHON.is_file(), reason=f"{LEROBOT_PYTHON} is missing: run `make lerobot-env`"),
]

WIDTH, HEIGHT, FPS, STRIDE = 96, 80, 20, 4
RECORDINGS = {"rec-a": ("test", 7), "rec-b": ("train", 5), "rec-c": ("val", 6)}  # split, stride decisions
INSTRUCTION = "Navigate the endoscope through the lumen."
WINDOW, BATCH = 5, 4
# Mean absolute errors (uint8 levels) of LeRobot's decoded frames. Against the stored frames,
# the loss of mp4v itself (the bound of tests/test_lerobot_export.py): 4.5 to 4.7 measured
# on these colour waves, 2.3 to 2.9 on the phantom's frames. Against OpenCV's decoding of the
# same file: 0 measured (both are FFmpeg's decoder); the bound allows another FFmpeg build's
# rounding in YUV to RGB.
FRAME_MAE, DECODER_MAE = 6.0, 0.5


def _frame(phase: int) -> np.ndarray:
    """Smooth colour waves that travel a few pixels per ``phase``: far from any other phase's frame."""
    ys, xs = np.mgrid[:HEIGHT, :WIDTH]
    waves = [(xs + 3 * phase) / 40, (ys + 2 * phase) / 36, (xs + ys + 5 * phase) / 50]
    return np.stack([128 + 90 * np.sin(2 * np.pi * w) for w in waves], axis=-1).round().astype(np.uint8)


def _write_dataset(root: Path) -> None:
    """An assembled data/endocausal with what the export reads: decisions, frames, info."""
    layout = DatasetLayout(root)
    layout.frames_dir.mkdir()
    layout.meta_dir.mkdir()
    decisions, frame_indices = [], {}
    for r, (recording, (split, steps)) in enumerate(RECORDINGS.items()):
        frame_indices[recording] = [k * STRIDE for k in range(steps)]
        np.save(layout.frames(recording), np.stack([_frame(10 * r + k) for k in range(steps)]), allow_pickle=False)
        decisions += [
            SplitDecision.model_validate(
                _decision("original", k * STRIDE, list(MotionAction)[(r + k) % 10], "explore_lumen").model_dump()
                | {
                    "episode_id": f"{recording}-original",
                    "recording_id": recording,
                    "step": k + 1,
                    "image_width": WIDTH,
                    "image_height": HEIGHT,
                    "split": split,
                }
            )
            for k in range(steps)
        ]
    write_table(decisions, SplitDecision, layout.table("decisions"))
    write_table(frame_locations(frame_indices), FrameLocation, layout.table("frames_index"))
    write_table([], AugmentVariant, layout.table("augment_variants"))
    info = {"instruction": INSTRUCTION, "version": "0.1.0", "params_hash": "0" * 64, "code_version": "test"}
    layout.info.write_text(json.dumps(info))


@dataclass(frozen=True)
class Export:
    root: Path
    info: dict[str, Any]
    episodes: list[dict[str, Any]]
    rows: pd.DataFrame  # the data parquet rows, by LeRobot index
    stored: np.ndarray  # the stored frame of each row, (n, H, W, 3) uint8
    decoded: np.ndarray  # the same frames decoded from the export's videos by OpenCV


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Export:
    root = tmp_path_factory.mktemp("endocausal")
    _write_dataset(root)
    out = root.parent / "lerobot"
    info = export_lerobot(root, out, LeRobotParams(episodes_per_file=2), fps=FPS, stride=STRIDE)
    rows = pd.concat(pd.read_parquet(p) for p in sorted(out.glob("data/chunk-*/file-*.parquet")))
    rows = rows.set_index("index").sort_index()
    frames = {r: np.load(DatasetLayout(root).frames(r)) for r in RECORDINGS}
    stored = np.stack(
        [frames[r][f // STRIDE] for r, f in zip(rows["endocausal.recording_id"], rows["endocausal.source_frame_index"])]
    )
    videos = sorted(out.glob(f"videos/{VIDEO_KEY}/chunk-*/file-*.mp4"))
    decoded = np.stack([frame for video in videos for frame in iter_video_frames(video)])
    assert len(videos) == 2 and len(decoded) == len(rows)
    return Export(out, info, pq.read_table(out / EPISODES_PATH).to_pylist(), rows, stored, decoded)


@dataclass(frozen=True)
class Read:
    result: dict[str, Any]
    frames: dict[str, np.ndarray]


@pytest.fixture(scope="module")
def read(export: Export, tmp_path_factory: pytest.TempPathFactory) -> Read:
    """What tests/lerobot_read.py, run in .venv-lerobot, reads: the first and last frame of each
    episode, a window ending 2 frames into the second episode of the first video file, and a
    batch of the test split (alone in the second video file)."""
    out = tmp_path_factory.mktemp("lerobot-read")
    ends = [i for e in export.episodes for i in (e["dataset_from_index"], e["dataset_to_index"] - 1)]
    request = {
        "repo_id": "endocausal/test",
        "root": str(export.root),
        "video_key": VIDEO_KEY,
        "items": ends,
        "window": {"index": export.episodes[1]["dataset_from_index"] + 2, "frames": WINDOW},
        "split": "test",
        "batch_size": BATCH,
    }
    (out / "request.json").write_text(json.dumps(request))
    offline = {"HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "HF_HOME": str(out / "hf")}  # no cache outside tmp
    run = subprocess.run(
        [str(LEROBOT_PYTHON), "-I", str(TESTS / "lerobot_read.py"), str(out / "request.json"), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **offline},
    )
    assert run.returncode == 0, run.stderr[-4000:]
    with np.load(out / "frames.npz") as frames:
        return Read(json.loads((out / "read.json").read_text()), dict(frames))


def _rgb(frame: np.ndarray) -> np.ndarray:
    """LeRobot's float (3, H, W) frame in [0, 1] as uint8 (H, W, 3)."""
    assert frame.dtype == np.float32 and frame.shape == (3, HEIGHT, WIDTH)
    assert 0 <= frame.min() and frame.max() <= 1
    return np.rint(frame * 255).astype(np.uint8).transpose(1, 2, 0)


def _mae(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(int) - b.astype(int)).mean())


def test_episode_and_split_ranges_are_ours(export: Export, read: Read) -> None:
    got, info = read.result, export.info
    assert (got["num_frames"], got["num_episodes"], got["fps"]) == (info["total_frames"], 3, FPS / STRIDE)
    assert got["splits"] == info["splits"] == {"train": "0:1", "val": "1:2", "test": "2:3"}
    assert got["episodes"] == [
        {k: e[k] for k in ("episode_index", "length", "dataset_from_index", "dataset_to_index")}
        for e in export.episodes
    ]
    assert [e["length"] for e in export.episodes] == [RECORDINGS[r][1] for r in ("rec-b", "rec-c", "rec-a")]
    for item in got["items"]:
        episode = export.episodes[item["episode_index"]]
        row = export.rows.loc[item["index"]]
        assert episode["dataset_from_index"] <= item["index"] < episode["dataset_to_index"]
        assert item["frame_index"] == item["index"] - episode["dataset_from_index"] == row["frame_index"]
        assert item["timestamp"] == pytest.approx(item["frame_index"] * STRIDE / FPS)
        assert item["next.done"] == (item["index"] == episode["dataset_to_index"] - 1)
        assert (item["task"], item["task_index"]) == (INSTRUCTION, 0)
        assert item["endocausal.episode_id"] == episode["endocausal.episode_id"] == row["endocausal.episode_id"]
        assert item["endocausal.split"] == episode["endocausal.split"]
        assert item["action"] == list(row["action"]) and item["observation.state"] == list(row["observation.state"])
    test = export.episodes[2]
    assert got["split_frames"] == test["length"]
    assert got["batch"] == {
        "index": list(range(test["dataset_from_index"], test["dataset_from_index"] + BATCH)),
        "episode_index": [2] * BATCH,
        "endocausal.split": ["test"] * BATCH,
    }


def test_decoded_frames_are_the_stored_frames(export: Export, read: Read) -> None:
    first = export.episodes[1]["dataset_from_index"]
    window_indices = [max(first + 2 + d, first) for d in range(1 - WINDOW, 1)]  # clamped at the episode's start
    window = read.result["window"]
    assert window["video_is_pad"] == window["action_is_pad"] == [True, True] + [False] * (WINDOW - 2)
    assert window["action"] == [list(export.rows.loc[i, "action"]) for i in window_indices]
    assert read.frames["window"].shape[0] == WINDOW and read.frames["batch"].shape[0] == BATCH
    frames = [(read.frames[f"item-{item['index']}"], item["index"]) for item in read.result["items"]]
    frames += zip(read.frames["window"], window_indices)
    frames += zip(read.frames["batch"], read.result["batch"]["index"])
    stored_mae, decoder_mae = [], []
    for frame, index in frames:
        rgb = _rgb(frame)
        assert int(np.argmin([_mae(rgb, s) for s in export.stored])) == index  # this frame, not a neighbour
        stored_mae.append(_mae(rgb, export.stored[index]))
        decoder_mae.append(_mae(rgb, export.decoded[index]))
    low, high = min(stored_mae), max(stored_mae)
    print(f"{len(frames)} frames: MAE vs stored {low:.2f} to {high:.2f}, vs OpenCV {max(decoder_mae):.2f}")
    assert max(stored_mae) < FRAME_MAE and max(decoder_mae) < DECODER_MAE
