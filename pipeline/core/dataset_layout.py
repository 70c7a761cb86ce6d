"""The assembled dataset directory (data/endocausal): where each part lies, and what it counts.

``DatasetLayout`` names every path under the root: ``tables/<name>.parquet`` (the tables of
``schemas.dataset.DATASET_TABLES``), ``frames/<recording_id>.npy`` (and an augmented variant's
written ``frames/<episode_id>.npy``), ``pointmaps/<episode_id>.npy``, ``meta/info.json``
(counts, code version, params hash), ``meta/params.json`` (the parameters it was built with),
``meta/stats.json``, ``plots/*.csv`` and ``README.md``. Assembly writes them; the audit,
provenance, the LeRobot export and the training loader read them. ``open_dataset`` adds the raw
directory and the info and parameters, all that provenance and the audit need.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pipeline.config import Params
from schemas.dataset import FrameLocation
from schemas.errors import EndoCausalError
from schemas.vocab import ORIGINAL, Split

TABLES, FRAMES, POINTMAPS, META, PLOTS = "tables", "frames", "pointmaps", "meta", "plots"
INFO, PARAMS, STATS = f"{META}/info.json", f"{META}/params.json", f"{META}/stats.json"
CARD = "README.md"


def frames_file(stem: str) -> str:
    """``frames/<stem>.npy`` relative to the root: a recording's stored frames, or an augmented
    variant's written ones (``stem`` its episode id, augment.write_frames)."""
    return f"{FRAMES}/{stem}.npy"


def pointmap_file(name: str) -> str:
    """``pointmaps/<name>`` relative to the root, ``name`` a ``PointMapIndex.file``."""
    return f"{POINTMAPS}/{name}"


@dataclass(frozen=True)
class DatasetLayout:
    """The paths of an assembled dataset at ``root``."""

    root: Path

    def path(self, relative: str) -> Path:
        """A path the tables hold relative to the root (``FrameLocation.file``, ``AugmentVariant.frames_path``)."""
        return self.root / relative

    @property
    def tables_dir(self) -> Path:
        return self.root / TABLES

    def table(self, name: str) -> Path:
        return self.tables_dir / f"{name}.parquet"

    @property
    def frames_dir(self) -> Path:
        return self.root / FRAMES

    def frames(self, recording_id: str) -> Path:
        return self.path(frames_file(recording_id))

    @property
    def pointmaps_dir(self) -> Path:
        return self.root / POINTMAPS

    def pointmap(self, episode_id: str) -> Path:
        return self.path(pointmap_file(f"{episode_id}.npy"))

    @property
    def meta_dir(self) -> Path:
        return self.root / META

    @property
    def info(self) -> Path:
        return self.path(INFO)

    @property
    def params(self) -> Path:
        return self.path(PARAMS)

    @property
    def stats(self) -> Path:
        return self.path(STATS)

    @property
    def plots_dir(self) -> Path:
        return self.root / PLOTS

    @property
    def card(self) -> Path:
        return self.path(CARD)

    def read_info(self) -> dict[str, Any]:
        return json.loads(self.info.read_text())


def frame_locations(frames: Mapping[str, Sequence[int]]) -> list[FrameLocation]:
    """Where each recording's stored frames (increasing indices) lie: ``frames/<recording>.npy``, row by row."""
    return [
        FrameLocation(recording_id=r, frame_index=f, file=frames_file(r), row=i)
        for r, indices in frames.items()
        for i, f in enumerate(indices)
    ]


def dataset_counts(
    recordings: int, variants: Sequence[str], splits: Sequence[str], frames: int, views: int
) -> dict[str, Any]:
    """info.json's counts from the episodes' variants and the decisions' splits."""
    return {
        "recordings": recordings,
        "episodes": {
            "original": sum(v == ORIGINAL for v in variants),
            "augmented": sum(v != ORIGINAL for v in variants),
        },
        "decisions": {s.value: sum(x == s for x in splits) for s in Split},
        "frames": frames,
        "pointmap_views": views,
    }


class DatasetDirError(EndoCausalError, ValueError):
    """The directory is not an assembled dataset: its info or parameters are missing or unreadable."""


@dataclass(frozen=True)
class DatasetDir:
    """An assembled dataset and the raw recordings it was built from."""

    layout: DatasetLayout
    raw: Path
    info: Mapping[str, Any]
    params: Params  # as built, from meta/params.json


def open_dataset(root: str | Path, raw: str | Path) -> DatasetDir:
    """Read ``root``'s info and parameters; errors name the file."""
    layout = DatasetLayout(Path(root))
    documents = []
    for path in (layout.info, layout.params):
        try:
            documents.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetDirError(f"{path}: not an assembled dataset ({exc})") from exc
    info, params = documents
    try:
        return DatasetDir(layout, Path(raw), info, Params.model_validate(params))
    except ValidationError as exc:
        raise DatasetDirError(f"{layout.params}: invalid parameters: {exc}") from exc
