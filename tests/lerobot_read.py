"""Reads a LeRobot export with LeRobot's own ``LeRobotDataset``; runs inside ``.venv-lerobot``.

``python tests/lerobot_read.py REQUEST.json OUT_DIR`` loads the local dataset with the PyAV
video backend (offline: the caller sets HF_HUB_OFFLINE and HF_DATASETS_OFFLINE) and writes
``OUT_DIR/read.json`` (metadata, the requested items' scalars, a history window's padding
and a DataLoader batch of one split) and ``OUT_DIR/frames.npz`` (the decoded frames as
LeRobot returns them: float32, channels first, in [0, 1]). Used by tests/test_lerobot_reader.py.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

SCALARS = ("index", "episode_index", "frame_index", "timestamp", "task_index", "next.done")
FIELDS = ("action", "observation.state", "task", "endocausal.episode_id", "endocausal.split")


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, torch.Tensor) else value


def main(request_path: str, out: str) -> None:
    request = json.loads(Path(request_path).read_text())
    video_key = request["video_key"]

    def load(**kwargs: Any) -> LeRobotDataset:
        return LeRobotDataset(request["repo_id"], root=request["root"], video_backend="pyav", **kwargs)

    dataset = load()
    frames: dict[str, np.ndarray] = {}
    items = []
    for index in request["items"]:
        item = dataset[index]
        frames[f"item-{index}"] = item[video_key].numpy()
        items.append({name: _plain(item[name]) for name in SCALARS + FIELDS})

    fps = dataset.fps
    deltas = [-k / fps for k in reversed(range(request["window"]["frames"]))]
    windowed = load(delta_timestamps={video_key: deltas, "action": deltas})
    window = windowed[request["window"]["index"]]
    frames["window"] = window[video_key].numpy()

    start, stop = map(int, dataset.meta.info["splits"][request["split"]].split(":"))
    split = load(episodes=list(range(start, stop)))
    loader = torch.utils.data.DataLoader(split, batch_size=request["batch_size"], shuffle=False)
    batch = next(iter(loader))
    frames["batch"] = batch[video_key].numpy()

    result = {
        "num_frames": dataset.num_frames,
        "num_episodes": dataset.num_episodes,
        "fps": fps,
        "splits": dataset.meta.info["splits"],
        "episodes": [
            {name: row[name] for name in ("episode_index", "length", "dataset_from_index", "dataset_to_index")}
            for row in dataset.meta.episodes
        ],
        "items": items,
        "window": {
            "action": _plain(window["action"]),
            "video_is_pad": _plain(window[f"{video_key}_is_pad"]),
            "action_is_pad": _plain(window["action_is_pad"]),
        },
        "split_frames": split.num_frames,
        "batch": {name: _plain(batch[name]) for name in ("index", "episode_index", "endocausal.split")},
    }
    np.savez(Path(out) / "frames.npz", **frames)
    (Path(out) / "read.json").write_text(json.dumps(result))


if __name__ == "__main__":
    main(*sys.argv[1:])
