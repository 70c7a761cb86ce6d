"""The assemble stage on a tiny simulated sample, built by `dvc repro` in a copy of the tree."""

from __future__ import annotations

import csv
import itertools
import json
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from pipeline.config import DATASET_SECTIONS, Params, dataset_params, dataset_params_hash, load_params
from pipeline.core.video import iter_video_frames
from pipeline.stages.assemble import _stats
from schemas.dataset import DATASET_TABLES, FrameLocation
from schemas.pointmaps import PointMapIndex
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import MotionAction, NavigationState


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
    assert list(info) == sorted(info) and "\n---\n\n# EndoCausal 0.1.0\n" in (root / "README.md").read_text()
    plots = ("motion_action", "navigation_state", "episode_length", "original_motion_action")
    for name in (*plots, "original_steering_by_state", "original_target_offset"):
        assert (root / f"plots/{name}.csv").read_text().count("\n") > 1


def _decision(
    variant: str,
    frame: int,
    action: str,
    state: str,
    target: tuple[float, float] | None = None,
    transition: bool = False,
) -> SplitDecision:
    """A decision of a 100 x 80 image (centre (50, 40)); a target (cx, cy), or none (teleop)."""
    cx, cy = target or (None, None)
    return SplitDecision(
        episode_id=f"r-{variant}",
        recording_id="r",
        variant=variant,
        step=frame + 1,
        frame_index=frame,
        is_transition=transition,
        image_width=100,
        image_height=80,
        target_source="teleop" if target is None else "lumen",
        target_cx=cx,
        target_cy=cy,
        motion_action=action,
        action_source="teleop" if target is None else "lumen",
        navigation_state=state,
        safety_constraint="none",
        reconstruction_action="no_change",
        reconstruction_state_prev="OFF",
        reconstruction_state="OFF",
        geometry_available=False,
        geometry_frames=[],
        opening_shape="not observable",
        reasoning="Observation: ...",
        lesion_present_polyp=False,
        lesion_present_ulcer=False,
        lesion_present_stenosis=False,
        write_polyp=False,
        write_ulcer=False,
        write_stenosis=False,
        needs_review=False,
        rule_version="1",
        params_hash="abc",
        source_annotation_ids=[],
        split="train",
    )


def test_stride_decision_stats_count_actions_steering_and_offsets_by_hand():
    decisions = [  # original stride decisions, offsets (dx, dy): (5, 3), (-30, -35), (45, 0), none, (0, 0)
        _decision("original", 0, "forward", "explore_lumen", (55, 43)),
        _decision("original", 4, "up_left", "explore_lumen", (20, 5)),
        _decision("original", 8, "right", "align_stenosis", (95, 40)),
        _decision("original", 12, "backward", "explore_lumen"),
        _decision("original", 16, "stop", "completed", (50, 40)),
        _decision("original", 17, "left", "explore_lumen", (0, 0), transition=True),  # no decision step: left out
        _decision("aug-1", 0, "down", "align_stenosis", (50, 70)),
        _decision("aug-1", 4, "forward", "align_stenosis", (52, 38)),
    ]
    stride = _stats(decisions, [], tau_a=20)["stride_decisions"]
    assert stride["tau_a"] == 20 and len(stride["steering_actions"]) == 8
    original, augmented = stride["original"], stride["augmented"]
    assert original["decisions"] == 5 and augmented["decisions"] == 2
    expected = {"forward": 1, "up_left": 1, "right": 1, "backward": 1, "stop": 1}
    assert original["motion_action"] == {
        a.value: {"count": expected.get(a, 0), "share": expected.get(a, 0) / 5} for a in MotionAction
    }
    assert original["steering_share"] == 0.4 and augmented["steering_share"] == 0.5
    assert original["steering_by_state"]["explore_lumen"] == {"decisions": 3, "steering": 1, "share": 0.3333}
    assert original["steering_by_state"]["align_stenosis"] == {"decisions": 1, "steering": 1, "share": 1.0}
    assert original["steering_by_state"]["completed"] == {"decisions": 1, "steering": 0, "share": 0.0}
    assert original["steering_by_state"]["traverse_stenosis"] == {"decisions": 0, "steering": 0, "share": None}
    assert set(original["steering_by_state"]) == {n.value for n in NavigationState}
    assert augmented["steering_by_state"]["align_stenosis"] == {"decisions": 2, "steering": 1, "share": 0.5}

    offset = original["target_offset"]
    assert offset["bin_px"] == 10 and offset["with_target"] == 4 and offset["no_target"] == 1
    hist = {axis: {b["px"]: b["count"] for b in offset[axis]} for axis in ("dx", "dy", "chebyshev")}
    assert hist["dx"] == {-30: 1, -20: 0, -10: 0, 0: 2, 10: 0, 20: 0, 30: 0, 40: 1}
    assert hist["dy"] == {-40: 1, -30: 0, -20: 0, -10: 0, 0: 3}
    assert hist["chebyshev"] == {0: 2, 10: 0, 20: 0, 30: 1, 40: 1}  # of 5, 35, 45, 0
    assert offset["chebyshev_px"] == {"median": 20.0, "p90": 42.0, "p99": 44.7}
    assert offset["beyond_tau_a"] == {"count": 2, "share": 0.5}
    aug_offset = augmented["target_offset"]
    assert [b["px"] for b in aug_offset["dy"]] == [-10, 0, 10, 20, 30] and aug_offset["no_target"] == 0


def test_stats_plots_and_card_show_the_stride_decisions(built):
    root = built / "data/endocausal"
    stats = json.loads((root / "meta/stats.json").read_text())
    decisions = read_records(root / "tables/decisions.parquet", SplitDecision)
    stride = stats["stride_decisions"]
    for name, variant in (("original", lambda v: v == "original"), ("augmented", lambda v: v != "original")):
        rows = [d for d in decisions if variant(d.variant) and not d.is_transition]
        group = stride[name]
        assert group["decisions"] == len(rows) > 0
        assert sum(c["count"] for c in group["motion_action"].values()) == len(rows)
        assert sum(c["decisions"] for c in group["steering_by_state"].values()) == len(rows)
        offset = group["target_offset"]
        assert offset["with_target"] + offset["no_target"] == len(rows)
        assert all(sum(b["count"] for b in offset[axis]) == offset["with_target"] for axis in ("dx", "dy", "chebyshev"))
    assert list(stats) == ["episode_length", "motion_action", "navigation_state", "stride_decisions"]
    with (root / "plots/original_motion_action.csv").open() as handle:
        counts = {row["motion_action"]: int(row["count"]) for row in csv.DictReader(handle)}
    assert counts == {a: c["count"] for a, c in stride["original"]["motion_action"].items()}
    card = (root / "README.md").read_text()
    meta = yaml.safe_load(card.split("---\n")[1])  # the Hugging Face dataset-card front matter
    assert meta["task_categories"] == ["robotics"] and meta["license"] == "unknown"
    assert {c["config_name"]: c["data_files"] for c in meta["configs"]}["decisions"] == "tables/decisions.parquet"
    assert all((root / c["data_files"]).is_file() for c in meta["configs"])
    assert "## Steering" in card and "| **steering** |" in card and "| beyond tau_a |" in card
    assert "## Recordings left out\n\nNone: every ingested recording is in the dataset.\n" in card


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
