"""The assemble stage on a tiny simulated sample, built by `dvc repro` in a copy of the tree."""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.config import DATASET_SECTIONS, Params, dataset_params, dataset_params_hash, load_params
from pipeline.core.video import iter_video_frames
from schemas.dataset import DATASET_TABLES, FrameLocation
from schemas.pointmaps import PointMapIndex
from schemas.split import SplitDecision
from schemas.tables import read_records


@pytest.fixture(scope="module")
def built(dataset_project: Path) -> Path:
    """A copy of the project with 2 recordings at 96 x 80, reproduced through the assemble stage
    (built once per session, shared by every module that uses this fixture)."""
    return dataset_project


def test_info_counts_match_the_tables(built):
    root = built / "data/endocausal"
    info = json.loads((root / "meta/info.json").read_text())
    decisions = read_records(root / "tables/decisions.parquet", SplitDecision)
    episodes = pq.read_table(root / "tables/episodes.parquet").column("variant").to_pylist()
    counts = info["counts"]
    assert counts["recordings"] == 2
    assert counts["episodes"] == {"original": episodes.count("original"), "augmented": len(episodes) - 2}
    assert counts["decisions"] == {s: sum(d.split == s for d in decisions) for s in ("train", "val", "test")}
    assert counts["frames"] == pq.read_table(root / "tables/frames_index.parquet").num_rows
    assert counts["pointmap_views"] == pq.read_table(root / "tables/pointmap_index.parquet").num_rows
    assert info["version"] == "0.1.0" and len(info["params_hash"]) == 64
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=built, capture_output=True, text=True).stdout.strip()
    assert info["code_version"].removesuffix("+dirty") == head
    assert list(info) == sorted(info) and (root / "README.md").read_text().startswith("# EndoCausal 0.1.0")
    for name in ("motion_action", "navigation_state", "episode_length"):
        assert (root / f"plots/{name}.csv").read_text().count("\n") > 1


def test_every_decision_frame_is_stored_exactly(built):
    root = built / "data/endocausal"
    where = {
        (f.recording_id, f.frame_index): f for f in read_records(root / "tables/frames_index.parquet", FrameLocation)
    }
    decisions = read_records(root / "tables/decisions.parquet", SplitDecision)
    assert {(d.recording_id, d.frame_index) for d in decisions} == set(where)
    for recording in {d.recording_id for d in decisions}:
        stored = np.load(root / f"frames/{recording}.npy", mmap_mode="r")
        assert stored.dtype == np.uint8 and stored.shape[1:] == (80, 96, 3)
        rows = {f: loc.row for (r, f), loc in where.items() if r == recording}
        video = iter_video_frames(built / f"data/raw/{recording}/video.mp4")
        for index, rgb in itertools.islice(enumerate(video), max(rows) + 1):
            if index in rows:
                assert np.array_equal(stored[rows[index]], rgb)


def test_splits_do_not_leak_and_augmented_rows_are_train(built):
    root = built / "data/endocausal"
    decisions = read_records(root / "tables/decisions.parquet", SplitDecision)
    placed: dict[str, set[str]] = {}
    for d in decisions:
        placed.setdefault(d.recording_id, set()).add(d.split)
    assert all(len(s) == 1 for s in placed.values())
    augmented = [d for d in decisions if d.variant != "original"]
    assert augmented and {d.split for d in augmented} == {"train"}
    splits = json.loads((root / "meta/info.json").read_text())["splits"]
    assert sorted(sum(splits.values(), [])) == sorted(placed)


def test_point_map_files_exist_with_their_shapes(built):
    root = built / "data/endocausal"
    index = read_records(root / "tables/pointmap_index.parquet", PointMapIndex)
    assert index
    for file in {v.file for v in index}:
        maps = np.load(root / "pointmaps" / file, mmap_mode="r")
        rows = [v.index_in_file for v in index if v.file == file]
        assert (
            maps.dtype == np.float16
            and maps.shape == (len(rows), 4, 112, 112)
            and sorted(rows) == list(range(len(rows)))
        )


def test_the_dataset_carries_every_provenance_table_and_its_params(built):
    root = built / "data/endocausal"
    assert sorted(p.stem for p in (root / "tables").glob("*.parquet")) == sorted(DATASET_TABLES)
    for name, model in DATASET_TABLES.items():
        read_records(root / f"tables/{name}.parquet", model)
    for name, stage_output in (("manifest", "ingest/manifest"), ("proposals", "proposals/proposals")):
        assert pq.read_table(root / f"tables/{name}.parquet").equals(
            pq.read_table(built / f"data/{stage_output}.parquet")
        )
    stored = json.loads((root / "meta/params.json").read_text())
    params = load_params(built / "params.yaml")
    assert stored == dataset_params(params) and set(stored) == DATASET_SECTIONS
    assert (
        dataset_params_hash(Params.model_validate(stored))
        == json.loads((root / "meta/info.json").read_text())["params_hash"]
    )
