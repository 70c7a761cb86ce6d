"""The classical proposer: its cues on drawn frames, its tracker, and a simulated recording."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from annotator.masks import mask_iou
from pipeline.config import ClassicalParams, Params, load_params
from pipeline.core.video import iter_video_frames
from pipeline.proposers.classical import MODEL_ID, ClassicalProposer, Detection, Tracker
from pipeline.stages.sample import write_sample
from schemas.vocab import InstanceClass, ProposerBackend

PARAMS = ClassicalParams()
ALL = tuple(InstanceClass)
H, W = 256, 320


def _disc(cx: float, cy: float, r: float) -> np.ndarray:
    ys, xs = np.mgrid[:H, :W]
    return (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r


def _tunnel(cx: float, cy: float, r: float) -> np.ndarray:
    """Pink wall darkening towards a far lumen of radius ``r``, which is nearly black."""
    ys, xs = np.mgrid[:H, :W]
    d = np.hypot(xs - cx, ys - cy)
    shade = np.where(d < r, 0.05 + 0.1 * d / r, np.clip(0.35 + 0.65 * (d - r) / (2 * r), 0, 1))
    return np.clip(np.array([215, 175, 160])[None, None] * shade[..., None], 0, 255).astype(np.uint8)


def _classes(found: list[Detection]) -> dict[InstanceClass, list[np.ndarray]]:
    out: dict[InstanceClass, list[np.ndarray]] = {}
    for d in found:
        out.setdefault(d.instance_class, []).append(d.mask)
    return out


def test_dark_far_region_is_the_lumen():
    frame = _tunnel(150, 120, 36)
    found = _classes(ClassicalProposer(PARAMS, ALL).detect(frame))
    assert set(found) == {InstanceClass.LUMEN}
    lumen = found[InstanceClass.LUMEN][0]
    assert lumen.shape == (H, W) and lumen.dtype == bool
    assert mask_iou(lumen, _disc(150, 120, 36)) > 0.85


def test_small_dark_hole_in_a_lit_face_is_a_stenosis():
    frame = np.full((H, W, 3), (200, 165, 150), np.uint8)
    frame[_disc(170, 130, 60)] = (150, 122, 110)  # the narrowing's face, lit head-on
    hole = _disc(170, 130, 12)
    frame[hole] = (12, 10, 9)
    found = _classes(ClassicalProposer(PARAMS, ALL).detect(frame))
    assert InstanceClass.STENOSIS in found and InstanceClass.LUMEN not in found
    assert mask_iou(found[InstanceClass.STENOSIS][0], hole) > 0.7


def test_red_dome_is_a_polyp_and_pale_patch_with_red_rim_an_ulcer():
    frame = np.full((H, W, 3), (200, 165, 150), np.uint8)
    polyp, ulcer = _disc(80, 80, 16), _disc(230, 170, 18)
    frame[polyp] = (215, 135, 125)
    frame[_disc(230, 170, 21)] = (205, 130, 120)
    frame[ulcer] = (200, 196, 160)
    frame = cv2.GaussianBlur(frame, (0, 0), 1.0)
    found = _classes(ClassicalProposer(PARAMS, (InstanceClass.POLYP, InstanceClass.ULCER)).detect(frame))
    assert len(found[InstanceClass.POLYP]) == 1 and len(found[InstanceClass.ULCER]) == 1
    assert mask_iou(found[InstanceClass.POLYP][0], polyp) > 0.6
    assert mask_iou(found[InstanceClass.ULCER][0], ulcer) > 0.6


def test_tracker_keeps_ids_while_objects_move_and_ends_lost_tracks():
    tracker = Tracker(PARAMS)
    shape = (128, 160)

    def blob(x: int) -> Detection:
        mask = np.zeros(shape, bool)
        mask[40:60, x : x + 20] = True
        return Detection(InstanceClass.POLYP, mask, 0.5)

    ids = [tracker.assign(f, [blob(10 + 3 * f), blob(120 - 3 * f)]) for f in range(6)]
    assert all(frame_ids == ids[0] for frame_ids in ids) and len(set(ids[0])) == 2
    assert tracker.assign(6 + PARAMS.track_max_gap + 2, [blob(28)]) == [2], "a track lost too long ends"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """One simulated recording at 160x128 (the raw layout of ``endocausal sample``)."""
    root = tmp_path_factory.mktemp("sample")
    base = load_params("params.yaml")
    params: Params = base.model_copy(
        update={"sample": base.sample.model_copy(update={"recordings": 1, "width": 160, "height": 128})}
    )
    write_sample(params, root / "raw", root / "ann", root / "gt")
    return next((root / "raw").iterdir()) / "video.mp4"


def _run(video: Path, prompts: tuple[InstanceClass, ...]) -> list:
    proposer = ClassicalProposer(load_params("params.yaml").propose.classical, prompts)
    return list(proposer.propose(iter_video_frames(video), 0))


def test_proposals_on_a_recording_are_deterministic_with_stable_tracks(recording):
    first, second = _run(recording, ALL), _run(recording, ALL)
    assert [(p.frame_index, p.track_id, p.instance_class, p.score, p.mask.tobytes()) for p in first] == [
        (p.frame_index, p.track_id, p.instance_class, p.score, p.mask.tobytes()) for p in second
    ]
    assert [p.frame_index for p in first] == sorted(p.frame_index for p in first)
    assert all(0 <= p.score <= 1 and p.mask.shape == (128, 160) and p.prompt is None for p in first)
    assert len({(p.frame_index, p.track_id) for p in first}) == len(first), "one proposal per track and frame"
    assert all(len({p.instance_class for p in first if p.track_id == t}) == 1 for t in {p.track_id for p in first})
    lumen = [p for p in first if p.instance_class is InstanceClass.LUMEN]
    longest = max(np.bincount([p.track_id for p in lumen]))
    # Where a flexure or a fold hides the lumen for longer than track_max_gap, its track restarts.
    assert len(lumen) > 50 and longest >= 0.4 * len(lumen), "the lumen keeps one track through most of the approach"


def test_only_prompted_classes_are_proposed(recording):
    polyps_only = _run(recording, (InstanceClass.POLYP, InstanceClass.STENOSIS))
    assert {p.instance_class for p in polyps_only} <= {InstanceClass.POLYP, InstanceClass.STENOSIS}
    full = [p for p in _run(recording, ALL) if p.instance_class is InstanceClass.STENOSIS]
    subset = [p for p in polyps_only if p.instance_class is InstanceClass.STENOSIS]
    assert [(p.frame_index, p.mask.tobytes()) for p in subset] == [(p.frame_index, p.mask.tobytes()) for p in full]


def test_provenance():
    proposer = ClassicalProposer(PARAMS, ALL)
    assert proposer.backend is ProposerBackend.CLASSICAL
    assert proposer.model_id == MODEL_ID and proposer.checkpoint_sha256 is None
