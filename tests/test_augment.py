"""Augmentation (SPEC §3.15): transforms, relabelled variants, the stage."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.config import AugmentParams, ExecutorParams, LabelParams, Params, load_params
from pipeline.core.augment import AugmentTransform, augmented_inputs, variant_seed
from pipeline.core.labelling import EpisodeInputs, label_episode
from pipeline.core.raw_layout import VIDEO
from pipeline.core.video import iter_video_frames, write_video
from pipeline.stages.augment import augment
from schemas.augment import AugmentVariant
from schemas.records import Decision, Event, FrameRecord, Hull, InstanceAnnotation, RecordingMetadata
from schemas.split import SplitAssignment
from schemas.tables import read_records, write_table
from schemas.vocab import InstanceClass, MotionAction, OpeningShape, Organ, RecoveryKind, Split, TargetSource
from tests.label_fixtures import REC, Box, hull, inputs, timeline_events

ROOT = Path(__file__).resolve().parents[1]
W, H = 320, 256
LABELS = LabelParams()
S, L, P, U = InstanceClass.STENOSIS, InstanceClass.LUMEN, InstanceClass.POLYP, InstanceClass.ULCER
SWAP = {"x": {"left": "right", "right": "left"}, "y": {"up": "down", "down": "up", "upper": "lower", "lower": "upper"}}


def _transform(**kwargs: object) -> AugmentTransform:
    return AugmentTransform(**{"variant": "aug-1", "seed": 0, "width": W, "height": H, **kwargs})


def _episode() -> EpisodeInputs:
    """Lumen, stenosis and lesion boxes, frames without a target (teleop), a recovery, an off-stride event."""
    boxes = [
        Box(4, L, 20, 20, 80, 70),
        Box(8, L, 250, 30, 310, 90),
        Box(8, P, 100, 150, 130, 180),
        Box(12, U, 200, 200, 240, 240),
        Box(16, S, 180, 68, 220, 108),  # offset exactly (+40, -40): on tau_a, so forward
        Box(20, S, 10, 200, 60, 250),
        Box(24, S, 260, 10, 300, 50),
        Box(24, P, 200, 40, 240, 80),
        Box(28, S, 150, 118, 170, 138),
        Box(32, S, 0, 100, 40, 140),
        Box(36, L, 130, 0, 190, 40),
        Box(44, S, 280, 200, 320, 256),
    ]
    events = timeline_events([4, 16, 25, 32, 40, 48, 56], recoveries=((20, 22, RecoveryKind.WALL_PROXIMITY),))
    actions = [list(MotionAction)[f % len(MotionAction)] for f in range(60)]
    return inputs(60, events, boxes, actions, W, H)


def _mirror_action(action: MotionAction, axes: str) -> MotionAction:
    words = action.value.split("_")
    for axis in axes:
        words = [SWAP[axis].get(w, w) for w in words]
    return MotionAction("_".join(words))


def _mirror_text(text: str, axes: str) -> str:
    """The reasoning of the mirrored frame: words swapped, offsets negated, lesion phrases re-sorted."""
    for axis in axes:
        text = re.sub(r"\b(" + "|".join(SWAP[axis]) + r")\b", lambda m, a=axis: SWAP[a][m.group(1)], text)

    def negate(match: re.Match) -> str:
        dx, dy = int(match.group(1)), int(match.group(2))
        dx, dy = (-dx if "x" in axes else dx), (-dy if "y" in axes else dy)
        return f"offset ({dx:+d}, {dy:+d}) px"

    text = re.sub(r"offset \(([+-]\d+), ([+-]\d+)\) px", negate, text)
    head, _, rest = text.partition(". Interpretation")
    parts = head.removeprefix("Observation: ").split("; ")
    return "Observation: " + "; ".join(sorted(parts[:-1]) + parts[-1:]) + ". Interpretation" + rest


@pytest.mark.parametrize("axes", ["x", "y", "xy"])
def test_flips_map_actions_targets_and_words_exactly(axes):
    episode = _episode()
    transform = _transform(hflip="x" in axes, vflip="y" in axes)
    original, _ = label_episode(episode, LABELS)
    flipped, report = label_episode(augmented_inputs(episode, transform, LABELS.tau_a), LABELS, "aug-1")
    assert len(flipped) == len(original) and report.episode_id == f"{REC}-aug-1"
    assert {d.target_source for d in original} == set(TargetSource)
    assert any(d.motion_action.value.count("_") for d in original)  # diagonal actions are covered too
    for a, b in zip(original, flipped):
        assert b.motion_action is _mirror_action(a.motion_action, axes)
        assert b.reasoning == _mirror_text(a.reasoning, axes)
        if a.target_cx is not None:
            assert b.target_cx == (W - a.target_cx if "x" in axes else a.target_cx)
            assert b.target_cy == (H - a.target_cy if "y" in axes else a.target_cy)
        same = ("frame_index", "target_source", "navigation_state", "safety_constraint", "reconstruction_action")
        assert [getattr(a, f) for f in same] == [getattr(b, f) for f in same]
        assert (b.geometry_available, b.opening_shape) == (False, OpeningShape.NOT_OBSERVABLE)


def test_teleop_directions_follow_the_transform():
    for action in MotionAction:
        assert _transform(hflip=True).action(action, 40) is _mirror_action(action, "x")
        assert _transform(vflip=True).action(action, 40) is _mirror_action(action, "y")
    quarter = _transform(rotation_deg=90)  # counter-clockwise on screen: right -> up -> left
    assert [quarter.action(a, 40) for a in (MotionAction.RIGHT, MotionAction.UP, MotionAction.DOWN_LEFT)] == [
        MotionAction.UP,
        MotionAction.LEFT,
        MotionAction.DOWN_RIGHT,
    ]
    assert _transform(rotation_deg=30).action(MotionAction.FORWARD, 40) is MotionAction.FORWARD


@pytest.mark.parametrize(
    ("degrees", "centre", "expected"),
    [
        (90, (160, 28), MotionAction.UP),  # (+100, 0) turned counter-clockwise on screen (y down) -> (0, -100)
        (-90, (160, 228), MotionAction.DOWN),
        (180, (60, 128), MotionAction.LEFT),
        (45, (160 + 100 / 2**0.5, 128 - 100 / 2**0.5), MotionAction.UP_RIGHT),
        (20, (160 + 100 * np.cos(np.radians(20)), 128 - 100 * np.sin(np.radians(20))), MotionAction.RIGHT),
    ],
)
def test_rotating_a_known_hull_gives_the_hand_computed_action(degrees, centre, expected):
    stenosis = [Box(f, S, 240, 108, 280, 148) for f in range(4, 56, 4)]  # centred at (+100, 0) from the centre
    events = timeline_events([4, 16, 24, 32, 40, 48, 56])
    episode = inputs(60, events, stenosis, width=W, height=H)
    assert {d.motion_action for d in label_episode(episode, LABELS)[0] if d.frame_index < 56} == {MotionAction.RIGHT}
    decisions, _ = label_episode(
        augmented_inputs(episode, _transform(rotation_deg=degrees), LABELS.tau_a), LABELS, "aug-1"
    )
    steered = [d for d in decisions if d.frame_index < 56]
    assert {d.motion_action for d in steered} == {expected}
    assert all(d.target_cx == pytest.approx(centre[0]) and d.target_cy == pytest.approx(centre[1]) for d in steered)


def test_a_hull_rotated_out_of_the_frame_is_clipped_or_dropped():
    partly = hull(Box(0, S, 260, 108, 300, 148))  # +90 degrees: y from -12 to 28, cut at the top edge
    gone = hull(Box(0, P, 0, 0, 20, 20))  # +45 degrees carries the corner left of the frame
    (clipped,) = _transform(rotation_deg=90).hulls([partly])
    assert (clipped.centroid_x, clipped.centroid_y) == pytest.approx((160, 14))
    assert clipped.area == pytest.approx(40 * 28) and clipped.bbox == pytest.approx([140, 0, 40, 28])
    assert _transform(rotation_deg=90).points([[partly.centroid_x, partly.centroid_y]])[0] == pytest.approx([160, 8])
    assert _transform(rotation_deg=45).hulls([gone, partly])[0].annotation_id == partly.annotation_id
    assert len(_transform(rotation_deg=45).hulls([gone, partly])) == 1


def test_augmented_masks_stay_aligned_with_augmented_images():
    width, height, centre, radius = 96, 80, (30.0, 25.0), 9.0
    ys, xs = np.mgrid[0:height, 0:width] + 0.5  # pixel centres
    disc = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius**2
    image = np.where(disc[..., None], np.array([230, 190, 170], np.uint8), np.array([40, 30, 30], np.uint8))
    t = AugmentTransform(
        "aug-2",
        5,
        width,
        height,
        hflip=True,
        rotation_deg=30,
        brightness=1.1,
        contrast=0.9,
        saturation=1.2,
        gain_r=1.05,
        gain_g=0.95,
        blur_sigma=0.8,
    )
    moved_mask, moved_image = t.mask(disc), t.image(image)
    assert moved_mask.dtype == bool and moved_image.dtype == np.uint8 and not (moved_mask == disc).all()
    inside, outside = (
        t.image(np.full_like(image, image[y, x]))[height // 2, width // 2].mean() for y, x in ((25, 30), (0, 0))
    )
    bright = moved_image.mean(axis=-1) > (inside + outside) / 2
    assert (bright & moved_mask).sum() / (bright | moved_mask).sum() > 0.95  # 0.75 when 2 px off
    mask_centre = [xs[moved_mask].mean(), ys[moved_mask].mean()]
    assert mask_centre == pytest.approx(t.points([centre])[0], abs=0.3)
    assert (t.mask(disc.astype(np.uint8)) == moved_mask).all()


def test_draw_is_deterministic_and_round_trips_through_its_record():
    params = AugmentParams()
    a, b = (AugmentTransform.draw("aug-3", variant_seed(1, REC, 3), params, W, H) for _ in range(2))
    assert a == b and a != AugmentTransform.draw("aug-3", variant_seed(2, REC, 3), params, W, H)
    assert abs(a.rotation_deg) <= 45 and AugmentTransform.from_record(a.record(REC)) == a
    assert a.record(REC).episode_id == f"{REC}-aug-3"


# --- the stage ---------------------------------------------------------------------------

SMALL_W, SMALL_H, FRAMES = 96, 80, 40


def _stage_inputs(root: Path, split: Split) -> dict[str, Path]:
    episode = inputs(
        FRAMES,
        timeline_events([0, 8, 13, 16, 20, 24, 32]),
        [Box(f, S, 60, 8, 90, 30) for f in range(0, FRAMES, 4)] + [Box(12, P, 5, 50, 25, 70)],
        width=SMALL_W,
        height=SMALL_H,
    )
    paths = {name: root / name for name in ("assignments.parquet", "hulls.parquet", "review", "ingest", "raw")}
    write_table(
        [SplitAssignment(recording_id=REC, organ=Organ.COLON, split=split)],
        SplitAssignment,
        paths["assignments.parquet"],
    )
    write_table(episode.hulls, Hull, paths["hulls.parquet"])
    write_table(episode.events, Event, paths["review"] / "events.parquet")
    write_table(episode.opening_shapes, InstanceAnnotation, paths["review"] / "instances.parquet")
    write_table([episode.metadata], RecordingMetadata, paths["ingest"] / "recordings.parquet")
    write_table(episode.commands, FrameRecord, paths["ingest"] / "frames.parquet")
    (paths["raw"] / REC).mkdir(parents=True)
    video = np.random.default_rng(0).integers(0, 256, (FRAMES, SMALL_H, SMALL_W, 3), dtype=np.uint8)
    write_video(video, 20, paths["raw"] / REC / VIDEO)
    return paths


def _params(**augment: object) -> Params:
    base = load_params(ROOT / "params.yaml")
    return base.model_copy(
        update={"executor": ExecutorParams(workers=1), "augment": base.augment.model_copy(update=augment)}
    )


def _run(paths: dict[str, Path], out: Path, params: Params):
    return augment(
        paths["assignments.parquet"],
        paths["hulls.parquet"],
        paths["review"],
        paths["ingest"],
        paths["raw"],
        out,
        params.augment,
        params.labels,
        params.executor,
    )


def test_training_recordings_get_seven_relabelled_variants_with_exact_frames(tmp_path):
    paths = _stage_inputs(tmp_path, Split.TRAIN)
    summary = _run(paths, tmp_path / "out", _params(write_frames=True, variants=7))  # SPEC 15's seven
    variants = read_records(tmp_path / "out/variants.parquet", AugmentVariant)
    decisions = read_records(tmp_path / "out/decisions.parquet", Decision)
    assert (summary.recordings, summary.variants) == (1, 7)
    assert [v.variant for v in variants] == [f"aug-{i}" for i in range(1, 8)]
    assert {d.episode_id for d in decisions} == {f"{REC}-aug-{i}" for i in range(1, 8)}
    assert pq.read_table(tmp_path / "out/episodes.parquet").num_rows == 7
    assert all(not d.geometry_available and d.opening_shape is OpeningShape.NOT_OBSERVABLE for d in decisions)
    assert any(d.is_transition for d in decisions)
    video = list(iter_video_frames(paths["raw"] / REC / VIDEO))
    for v in variants:
        t = AugmentTransform.from_record(v)
        steps = [d.frame_index for d in decisions if d.episode_id == v.episode_id and not d.is_transition]
        rendered = np.load(tmp_path / "out" / v.frames_path)
        assert rendered.shape == (len(steps), SMALL_H, SMALL_W, 3)
        assert all((rendered[i] == t.image(video[f])).all() for i, f in enumerate(steps))


@pytest.mark.parametrize("split", [Split.VAL, Split.TEST])
def test_validation_and_test_recordings_are_never_augmented(tmp_path, split):
    summary = _run(_stage_inputs(tmp_path, split), tmp_path / "out", _params(write_frames=True))
    assert (summary.recordings, summary.variants) == (0, 0)
    for table in ("variants", "decisions", "episodes"):
        assert pq.read_table(tmp_path / f"out/{table}.parquet").num_rows == 0
    assert not (tmp_path / "out/frames").exists()


def test_the_stage_is_deterministic_for_a_seed(tmp_path):
    paths = _stage_inputs(tmp_path, Split.TRAIN)
    tables = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        _run(paths, tmp_path / name, _params(variants=2, seed=seed))
        tables[name] = [(tmp_path / name / f"{table}.parquet").read_bytes() for table in ("variants", "decisions")]
    assert tables["a"] == tables["b"] and tables["a"][0] != tables["c"][0]
    assert all(v.frames_path is None for v in read_records(tmp_path / "a/variants.parquet", AugmentVariant))
