"""Export of the assembled dataset in the LeRobotDataset v3.0 layout, for users of that ecosystem.

One LeRobot frame per stride decision (transition samples are not frames), at
``fps / stride`` frames per second. Layout (replaced atomically as a whole)::

    meta/info.json                                   codebase_version v3.0, features, splits
    meta/stats.json                                  per-feature min / max / mean / std / count
    meta/tasks.parquet                               task_index, indexed by the task (the instruction)
    meta/episodes/chunk-000/file-000.parquet         one row per episode: length, index ranges, files
    data/chunk-CCC/file-FFF.parquet                  the frames of several episodes
    videos/observation.images.endoscope/chunk-CCC/file-FFF.mp4

``action`` is the canonical motor-command vector (yaw, pitch, axial_a, axial_b) of the
labelled motion action (pipeline.rules.motor_command), ``observation.state`` the executed
reconstruction state before the decision and the geometry flag; the six labelled fields,
the tagged target text and the provenance ids travel as extra columns. Episodes are
ordered by split (train, val, test), so LeRobot's ``splits`` are index ranges.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import groupby
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.config import LeRobotParams
from pipeline.core.augment import AugmentTransform
from pipeline.core.dataset_layout import DatasetLayout
from pipeline.rules.motor_command import motor_command
from pipeline.rules.output_format import DecisionOutput, format_output
from schemas.atomic import atomic_path
from schemas.augment import AugmentVariant
from schemas.dataset import FrameLocation
from schemas.errors import EndoCausalError
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ORIGINAL, ReconstructionState, Split

CODEBASE_VERSION = "v3.0"
VIDEO_KEY = "observation.images.endoscope"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
_LABELS = ("navigation_state", "safety_constraint", "opening_shape", "motion_action", "reconstruction_action")


class LeRobotExportError(EndoCausalError, ValueError):
    """The dataset cannot be written in the LeRobot layout (names the episode)."""


@dataclass(frozen=True)
class _Episode:
    index: int
    episode_id: str
    split: Split
    decisions: tuple[SplitDecision, ...]


def _episodes(dataset: DatasetLayout, include_augmented: bool) -> list[_Episode]:
    decisions = read_records(dataset.table("decisions"), SplitDecision)
    frames = [d for d in decisions if not d.is_transition and (include_augmented or d.variant == ORIGINAL)]
    order = {s: i for i, s in enumerate(Split)}
    frames.sort(key=lambda d: (order[d.split], d.episode_id, d.frame_index))
    return [
        _Episode(i, eid, group[0].split, tuple(group))
        for i, (eid, rows) in enumerate(groupby(frames, key=lambda d: d.episode_id))
        for group in [list(rows)]
    ]


def _size(episode: _Episode) -> tuple[int, int]:
    return episode.decisions[0].image_width, episode.decisions[0].image_height


def _files(episodes: Sequence[_Episode], per_file: int, chunks_size: int) -> Iterator[tuple[int, int, list[_Episode]]]:
    """(chunk, file, episodes) groups of ``per_file`` episodes; a new file also when the image size changes."""
    file_number = 0
    group: list[_Episode] = []
    for episode in episodes:
        if group and (len(group) == per_file or _size(episode) != _size(group[0])):
            yield divmod(file_number, chunks_size) + (group,)
            file_number, group = file_number + 1, []
        group.append(episode)
    if group:
        yield divmod(file_number, chunks_size) + (group,)


class _FrameSource:
    """Decision frames from data/endocausal/frames, re-rendered for augmented variants."""

    def __init__(self, dataset: DatasetLayout) -> None:
        self.dataset = dataset
        self.locations = {
            (f.recording_id, f.frame_index): (f.file, f.row)
            for f in read_records(dataset.table("frames_index"), FrameLocation)
        }
        self.transforms = {
            v.episode_id: AugmentTransform.from_record(v)
            for v in read_records(dataset.table("augment_variants"), AugmentVariant)
        }
        self._arrays: dict[str, np.ndarray] = {}

    def rgb(self, decision: SplitDecision) -> np.ndarray:
        try:
            file, row = self.locations[decision.recording_id, decision.frame_index]
        except KeyError:
            raise LeRobotExportError(
                f"episode {decision.episode_id} step {decision.step}: frame {decision.frame_index} "
                f"of {decision.recording_id} is not in {self.dataset.table('frames_index')}"
            ) from None
        if file not in self._arrays:
            self._arrays[file] = np.load(self.dataset.path(file), mmap_mode="r")
        rgb = np.array(self._arrays[file][row])
        transform = self.transforms.get(decision.episode_id)
        return transform.image(rgb) if transform is not None else rgb


def _target_text(d: SplitDecision) -> str:
    return format_output(DecisionOutput(reasoning=d.reasoning, **{name: getattr(d, name) for name in _LABELS}))


def _rows(episode: _Episode, first_index: int, fps: float) -> dict[str, list[Any]]:
    n = len(episode.decisions)
    rows: dict[str, list[Any]] = {
        "index": list(range(first_index, first_index + n)),
        "episode_index": [episode.index] * n,
        "frame_index": list(range(n)),
        "timestamp": [i / fps for i in range(n)],
        "task_index": [0] * n,
        "next.done": [i == n - 1 for i in range(n)],
        "action": [list(motor_command(d.motion_action)) for d in episode.decisions],
        "observation.state": [
            [float(d.reconstruction_state_prev is ReconstructionState.ON), float(d.geometry_available)]
            for d in episode.decisions
        ],
        "endocausal.episode_id": [d.episode_id for d in episode.decisions],
        "endocausal.recording_id": [d.recording_id for d in episode.decisions],
        "endocausal.split": [d.split.value for d in episode.decisions],
        "endocausal.step": [d.step for d in episode.decisions],
        "endocausal.source_frame_index": [d.frame_index for d in episode.decisions],
        "endocausal.needs_review": [d.needs_review for d in episode.decisions],
        "endocausal.reasoning": [d.reasoning for d in episode.decisions],
        "endocausal.target_text": [_target_text(d) for d in episode.decisions],
    }
    rows.update((f"endocausal.{name}", [getattr(d, name).value for d in episode.decisions]) for name in _LABELS)
    return rows


_DATA_TYPES: dict[str, pa.DataType] = {
    "index": pa.int64(),
    "episode_index": pa.int64(),
    "frame_index": pa.int64(),
    "timestamp": pa.float32(),
    "task_index": pa.int64(),
    "next.done": pa.bool_(),
    "action": pa.list_(pa.float32(), 4),
    "observation.state": pa.list_(pa.float32(), 2),
    "endocausal.step": pa.int64(),
    "endocausal.source_frame_index": pa.int64(),
    "endocausal.needs_review": pa.bool_(),
}


def _table(columns: dict[str, list[Any]]) -> pa.Table:
    return pa.table({name: pa.array(values, _DATA_TYPES.get(name, pa.string())) for name, values in columns.items()})


def _features(width: int, height: int, fps: float) -> dict[str, Any]:
    scalar = {"shape": [1], "names": None}
    features: dict[str, Any] = {
        VIDEO_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height,
                "video.width": width,
                "video.codec": "mp4v",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        },
        "action": {"dtype": "float32", "shape": [4], "names": ["yaw", "pitch", "axial_a", "axial_b"]},
        "observation.state": {
            "dtype": "float32",
            "shape": [2],
            "names": ["reconstruction_state_prev_on", "geometry_available"],
        },
        "timestamp": {"dtype": "float32", **scalar},
        "frame_index": {"dtype": "int64", **scalar},
        "episode_index": {"dtype": "int64", **scalar},
        "index": {"dtype": "int64", **scalar},
        "task_index": {"dtype": "int64", **scalar},
        "next.done": {"dtype": "bool", **scalar},
    }
    for name in _DATA_TYPES.keys() - features.keys():
        features[name] = {"dtype": {pa.int64(): "int64", pa.bool_(): "bool"}[_DATA_TYPES[name]], **scalar}
    for name in ("episode_id", "recording_id", "split", "reasoning", "target_text", *_LABELS):
        features[f"endocausal.{name}"] = {"dtype": "string", **scalar}
    return dict(sorted(features.items()))


def _stats(values: np.ndarray) -> dict[str, list[float] | list[int]]:
    values = values.reshape(len(values), -1).astype(np.float64)
    return {
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "count": [len(values)],
    }


class _ImageStats:
    """Per-channel statistics of the exported frames in [0, 1], shaped (3, 1, 1) as LeRobot keeps them."""

    def __init__(self) -> None:
        self.count = 0
        self.total = np.zeros(3)
        self.squares = np.zeros(3)
        self.low = np.full(3, np.inf)
        self.high = np.full(3, -np.inf)

    def add(self, rgb: np.ndarray) -> None:
        pixels = rgb.reshape(-1, 3).astype(np.float64) / 255
        self.count += len(pixels)
        self.total += pixels.sum(0)
        self.squares += (pixels**2).sum(0)
        self.low = np.minimum(self.low, pixels.min(0))
        self.high = np.maximum(self.high, pixels.max(0))

    def result(self, frames: int) -> dict[str, list[Any]]:
        mean = self.total / self.count
        std = np.sqrt(np.maximum(self.squares / self.count - mean**2, 0))
        named = {"min": self.low, "max": self.high, "mean": mean, "std": std}
        return {name: [[[float(v)]] for v in value] for name, value in named.items()} | {"count": [frames]}


def export_lerobot(root: Path, out_dir: Path, params: LeRobotParams, fps: float, stride: int) -> dict[str, Any]:
    """Write ``root`` (an assembled data/endocausal) to ``out_dir`` in the LeRobot v3.0 layout; returns info.json."""
    dataset = DatasetLayout(root)
    info_in = dataset.read_info()
    episodes = _episodes(dataset, params.include_augmented)
    if not episodes:
        raise LeRobotExportError(f"{root}: no decisions to export")
    rate = fps / stride
    source = _FrameSource(dataset)
    episode_rows: list[dict[str, Any]] = []
    numeric: dict[str, list[np.ndarray]] = {name: [] for name in _DATA_TYPES if name != "next.done"}
    image_stats = _ImageStats()
    shapes: set[tuple[int, int]] = set()
    with atomic_path(out_dir) as tmp:
        index = 0
        for chunk, file, group in _files(episodes, params.episodes_per_file, params.chunks_size):
            width, height = _size(group[0])
            shapes.add((width, height))
            where = {"chunk_index": chunk, "file_index": file}
            data_path = tmp / DATA_PATH.format(**where)
            video_path = tmp / VIDEO_PATH.format(video_key=VIDEO_KEY, **where)
            data_path.parent.mkdir(parents=True, exist_ok=True)
            video_path.parent.mkdir(parents=True, exist_ok=True)
            writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), rate, (width, height))
            if not writer.isOpened():
                raise LeRobotExportError(f"{video_path}: OpenCV cannot write mp4v video here")
            tables, video_frames = [], 0
            try:
                for episode in group:
                    for d in episode.decisions:
                        rgb = source.rgb(d)
                        image_stats.add(rgb)
                        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                    columns = _rows(episode, index, rate)
                    tables.append(_table(columns))
                    for name in numeric:
                        numeric[name].append(np.asarray(columns[name], np.float64))
                    n = len(episode.decisions)
                    episode_rows.append(
                        {
                            "episode_index": episode.index,
                            "tasks": [info_in["instruction"]],
                            "length": n,
                            "dataset_from_index": index,
                            "dataset_to_index": index + n,
                            "data/chunk_index": chunk,
                            "data/file_index": file,
                            f"videos/{VIDEO_KEY}/chunk_index": chunk,
                            f"videos/{VIDEO_KEY}/file_index": file,
                            f"videos/{VIDEO_KEY}/from_timestamp": video_frames / rate,
                            f"videos/{VIDEO_KEY}/to_timestamp": (video_frames + n) / rate,
                            "meta/episodes/chunk_index": 0,
                            "meta/episodes/file_index": 0,
                            "endocausal.episode_id": episode.episode_id,
                            "endocausal.split": episode.split.value,
                        }
                    )
                    index += n
                    video_frames += n
            finally:
                writer.release()
            pq.write_table(pa.concat_tables(tables), data_path)
        if len(shapes) > 1:
            raise LeRobotExportError(f"{root}: recordings of several image sizes {sorted(shapes)}; LeRobot needs one")
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), tmp / EPISODES_PATH)
        # LeRobot reads tasks.parquet with pandas: the task strings are the index, task_index the column.
        pd.DataFrame({"task_index": [0]}, index=[info_in["instruction"]]).to_parquet(tmp / "meta" / "tasks.parquet")
        splits = {
            s.value: f"{min(e.index for e in members)}:{max(e.index for e in members) + 1}"
            for s in Split
            if (members := [e for e in episodes if e.split is s])
        }
        width, height = shapes.pop()
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": params.robot_type,
            "total_episodes": len(episodes),
            "total_frames": index,
            "total_tasks": 1,
            "chunks_size": params.chunks_size,
            "fps": rate,
            "splits": splits,
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": _features(width, height, rate),
            "endocausal": {
                "dataset_version": info_in["version"],
                "params_hash": info_in["params_hash"],
                "code_version": info_in["code_version"],
                "source_fps": fps,
                "decision_stride": stride,
            },
        }
        stats = {name: _stats(np.concatenate(values)) for name, values in numeric.items()}
        stats[VIDEO_KEY] = image_stats.result(index)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    return info
