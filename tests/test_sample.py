"""Scripted episodes and the sample writer's raw layout."""

from __future__ import annotations

import csv
import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.config import Params, load_params
from pipeline.phantom.episode import RecordingSpec, simulate_episode
from pipeline.phantom.recordings import recording_specs
from pipeline.rules.motor_command import motor_command
from pipeline.rules.timeline import ORDER
from pipeline.stages.sample import write_sample
from schemas.records import RecordingMetadata
from schemas.vocab import OPENING_SHAPE_CLASSES, EventType, MotionAction, OpeningShape, Organ, Termination

REQUIRED_ORDER = list(ORDER)


def tiny_params(**sample) -> Params:
    base = load_params("params.yaml")
    update = {"width": 96, "height": 80, **sample}
    return base.model_copy(update={"sample": base.sample.model_copy(update=update)})


def _check_timeline(events, n_frames):
    ordered = [e for e in events if e.event_type is not EventType.RECOVERY]
    kinds = [e.event_type for e in ordered]
    required = [k for k in REQUIRED_ORDER if k is not EventType.DISTAL_END_CONFIRMATION]
    assert [k for k in kinds if k in required] == required, kinds
    assert kinds == [k for k in REQUIRED_ORDER if k in kinds], "events follow SPEC §3.5 order"
    frames = [e.frame_index for e in ordered]
    assert frames == sorted(frames) and frames[-1] < n_frames
    usable = ordered[0].frame_index
    for e in events:
        if e.event_type is EventType.RECOVERY:
            assert usable < e.frame_index <= e.end_frame_index < n_frames


@pytest.mark.parametrize(
    "organ, fraction, outcome",
    [
        (Organ.ESOPHAGUS, 0.0, Termination.COMPLETE),
        (Organ.COLON, 1.0, Termination.INCOMPLETE),
    ],
)
def test_scripted_episode_runs_through_the_phases(organ, fraction, outcome):
    params = tiny_params(incomplete_fraction=fraction, recovery_probability=1.0)
    episode = simulate_episode(RecordingSpec("t", organ, OpeningShape.ELLIPTICAL, 1, 1, seed=5), params)
    n = len(episode.actions)
    assert episode.rgb.shape == (n, 80, 96, 3) and episode.depth.shape == (n, 80, 96)
    _check_timeline(episode.events, n)
    termination = [e for e in episode.events if e.event_type is EventType.TERMINATION][0]
    assert termination.termination is outcome
    assert all(a is MotionAction.STOP for a in episode.actions[termination.frame_index :])
    recoveries = [e for e in episode.events if e.event_type is EventType.RECOVERY]
    assert recoveries, "a recovery segment was planned"
    for r in recoveries:
        assert {episode.actions[f] for f in range(r.frame_index, r.end_frame_index + 1)} == {MotionAction.BACKWARD}


def test_sample_specs_cover_both_organs_and_all_shapes():
    specs = recording_specs(load_params("params.yaml"))
    assert {s.organ for s in specs} == set(Organ)
    assert {s.opening_shape for s in specs} == set(OPENING_SHAPE_CLASSES)
    assert len({s.recording_id for s in specs}) == len(specs)


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def sample_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("sample")
    params = tiny_params(recordings=2)
    write_sample(params, root / "raw", root / "ann", root / "gt")
    return root, params


def test_sample_writes_the_lab_layout(sample_dirs):
    root, params = sample_dirs
    recordings = sorted(p.name for p in (root / "raw").iterdir())
    assert recordings == [s.recording_id for s in recording_specs(params)]
    for rec in recordings:
        meta = RecordingMetadata.model_validate_json((root / "raw" / rec / "metadata.json").read_text())
        cap = cv2.VideoCapture(str(root / "raw" / rec / "video.mp4"))
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(20)
        frames = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            assert frame.shape == (meta.height, meta.width, 3)
            frames += 1
        assert frames == meta.frame_count
        rows = list(csv.DictReader(open(root / "raw" / rec / "commands.csv")))
        assert [int(r["frame_index"]) for r in rows] == list(range(meta.frame_count))
        for r in rows:
            vector = (int(r["motor_yaw"]), int(r["motor_pitch"]), int(r["motor_axial_a"]), int(r["motor_axial_b"]))
            assert vector == motor_command(r["action"])
        depth = np.load(root / "gt" / rec / "depth.npz")["depth_mm_x100"]
        instances = np.load(root / "gt" / rec / "instances.npz")["instances"]
        assert depth.shape == instances.shape == (meta.frame_count, meta.height, meta.width)
        assert not (root / "raw" / rec / "depth.npz").exists(), "ground truth is kept apart"


def test_sample_cvat_xml_is_a_video_task(sample_dirs):
    root, params = sample_dirs
    spec = recording_specs(params)[0]
    tree = ET.parse(root / "ann" / f"{spec.recording_id}.xml").getroot()
    assert tree.findtext("version") == "1.1"
    size = int(tree.findtext("meta/task/size"))
    labels = {el.findtext("name") for el in tree.iter("label")}
    assert {"stenosis", "polyp", "ulcer", "lumen", "termination"} <= labels
    tracks = tree.findall("track")
    assert {t.get("label") for t in tracks} >= {"stenosis", "lumen"}
    for track in tracks:
        for poly in track.findall("polygon"):
            points = [tuple(map(float, p.split(","))) for p in poly.get("points").split(";")]
            assert len(points) >= 3 and 0 <= int(poly.get("frame")) < size
            if track.get("label") == "stenosis":
                assert poly.find("attribute[@name='opening_shape']").text == spec.opening_shape.value
    tags = [(int(t.get("frame")), t.get("label")) for t in tree.findall("tag")]
    assert [label for _, label in tags].count("termination") == 1
    usable = [f for f, label in tags if label == "usable_view"][0]
    assert all(f >= usable for f, _ in tags)


def test_sample_is_byte_identical_across_runs(sample_dirs, tmp_path):
    root, params = sample_dirs
    write_sample(params, tmp_path / "raw", tmp_path / "ann", tmp_path / "gt")
    for sub in ("raw", "ann", "gt"):
        assert _tree_digest(tmp_path / sub) == _tree_digest(root / sub)
