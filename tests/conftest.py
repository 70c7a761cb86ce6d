"""Shared fixtures: small but real raw recordings in the lab layout."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from pipeline.core.raw_layout import COMMANDS, METADATA, VIDEO, write_command_log
from pipeline.core.video import write_video
from schemas.records import Intrinsics, RecordingMetadata, RecordingSource
from schemas.vocab import MotionAction, Organ

RecordingWriter = Callable[..., Path]

# Property tests draw the same examples on every run, so CI never fails on a lucky draw.
settings.register_profile("endocausal", derandomize=True)
settings.load_profile("endocausal")


def _frame(index: int, width: int, height: int) -> np.ndarray:
    """A gradient that moves with ``index``, so the codec has real content to encode."""
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    channels = [(xs * 4 + index * 9) % 256, (ys * 5 + index * 7) % 256, ((xs + ys) * 3 + index * 11) % 256]
    return np.stack(channels, axis=-1).astype(np.uint8)


def write_raw_recording(
    root: Path,
    recording_id: str,
    *,
    frames: int = 12,
    width: int = 64,
    height: int = 48,
    fps: int = 20,
    video_fps: int | None = None,
    organ: Organ = Organ.COLON,
) -> Path:
    """Write ``root/<recording_id>/`` with video.mp4 (mp4v), commands.csv and metadata.json."""
    directory = root / recording_id
    directory.mkdir(parents=True)
    video = np.stack([_frame(index, width, height) for index in range(frames)])
    write_video(video, video_fps or fps, directory / VIDEO)
    actions = [list(MotionAction)[index % len(MotionAction)] for index in range(frames)]
    write_command_log(actions, fps, directory / COMMANDS)
    metadata = RecordingMetadata(
        recording_id=recording_id,
        organ=organ,
        fps=fps,
        width=width,
        height=height,
        frame_count=frames,
        intrinsics=Intrinsics(fx=40.0, fy=40.0, cx=width / 2, cy=height / 2),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
        generator="tests/conftest.py",
    )
    (directory / METADATA).write_text(metadata.model_dump_json(indent=2))
    return directory


@pytest.fixture
def raw_root(tmp_path: Path) -> Path:
    """An empty raw root; fill it with ``write_recording``."""
    root = tmp_path / "raw"
    root.mkdir()
    return root


@pytest.fixture
def write_recording(raw_root: Path) -> RecordingWriter:
    """Factory writing one valid recording under ``raw_root``; keyword arguments as write_raw_recording."""

    def write(recording_id: str, **kwargs: object) -> Path:
        return write_raw_recording(raw_root, recording_id, **kwargs)

    return write


@pytest.fixture(scope="session")
def dataset_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A project copy with the tiny dataset assembled (tests/dataset_fixtures.py), built once per session."""
    from tests.dataset_fixtures import build_dataset_project

    return build_dataset_project(tmp_path_factory.mktemp("dataset"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """For the slow run (`make test-slow`, ``--dist loadgroup``): the DVC end-to-end test is a
    group of its own and every other slow test one group, so each worker takes one and none
    waits queued behind the end-to-end test (pytest-xdist hands each worker two work units
    up front)."""
    for item in items:
        if item.get_closest_marker("slow"):
            group = "dvc-e2e" if item.path.name == "test_dvc_pipeline.py" else "beside-dvc-e2e"
            item.add_marker(pytest.mark.xdist_group(group))
