"""Label fidelity (issue #15, SPEC rules 8, 11, 12, 13): each rule in one place, and every
consumer of it agreeing on a recorded episode."""

from __future__ import annotations

import numpy as np
import pytest

from annotator.masks import mask_polygon, polygon_mask
from pipeline.config import LabelParams, load_params
from pipeline.core.hulls import convex_hulls
from pipeline.core.labelling import label_episode
from pipeline.evaluation.trials import judge_trial
from pipeline.phantom.anatomy import build_anatomy
from pipeline.phantom.render import instance_table
from pipeline.rules.geometry import GeometryClock, GeometryParams, recorded_availability
from pipeline.rules.output_format import DecisionOutput, format_output
from pipeline.rules.reasoning import quantised
from pipeline.rules.reconstruction import reconstruction_command
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.loop import DecisionRecord, EpisodeEnd, EpisodeResult
from pipeline.runtime.sim_backend import FrameTruth
from schemas.records import InstanceAnnotation
from schemas.vocab import (
    ActionSource,
    InstanceClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    Organ,
    ReconstructionAction,
    ReconstructionState,
    RecoveryKind,
)
from tests.label_fixtures import REC, Box, inputs, timeline_events
from tests.runtime_fixtures import worker
from training.errors import TrainingError
from training.prompting import check_token_budget
from training.tiny_backbone import train_tokenizer

ON, OFF = ReconstructionState.ON, ReconstructionState.OFF
# usable, confirmation, reconstruction start (off stride), entry, distal end, reconstruction stop (off stride), end
FRAMES = [2, 10, 23, 40, 70, 78, 90]


def _episode(boxes=(), frames=FRAMES, length=100, distal=True):
    events = timeline_events(frames, distal=distal, recoveries=((12, 15, RecoveryKind.WALL_PROXIMITY),))
    return label_episode(inputs(length, events, list(boxes)), LabelParams())


def test_the_command_is_the_executed_state_switch_on_every_stride_row():
    for distal in (True, False):
        decisions, _ = _episode(frames=FRAMES if distal else FRAMES[:4] + FRAMES[5:], distal=distal)
        stride = [d for d in decisions if not d.is_transition]
        for d in stride:
            assert d.reconstruction_action is reconstruction_command(
                d.reconstruction_state_prev, d.reconstruction_state
            )
        activate = [d for d in stride if d.reconstruction_action is ReconstructionAction.ACTIVATE_3D]
        assert len(activate) == 1 and activate[0].navigation_state is NavigationState.PREPARE_STENOSIS_ENTRY
        assert [d.frame_index for d in activate] == [24], "the first decision after the start frame 23"
        off = [d for d in stride if d.reconstruction_action is ReconstructionAction.DEACTIVATE_3D]
        assert [d.navigation_state for d in off] == [NavigationState.CONFIRM_STENOSIS_END]
        assert off[0].frame_index == (72 if distal else 80), "at the distal end, else after the stop frame"


def test_transition_samples_only_at_reconstruction_start_and_stop():
    decisions, _ = _episode()
    transitions = [(d.frame_index, d.reconstruction_action) for d in decisions if d.is_transition]
    assert transitions == [(23, ReconstructionAction.ACTIVATE_3D), (78, ReconstructionAction.DEACTIVATE_3D)]
    start = next(d for d in decisions if d.is_transition)
    assert (start.reconstruction_state_prev, start.geometry_available) == (OFF, False), (
        "read against the decision before"
    )


def test_geometry_only_after_an_on_state_and_a_completed_request():
    decisions, _ = _episode()
    for d in decisions:
        if d.reconstruction_state_prev is OFF:
            assert not d.geometry_available and not d.geometry_frames, d.frame_index
        assert all(f <= d.frame_index for f in d.geometry_frames)
    stride = {d.frame_index: d for d in decisions if not d.is_transition}
    assert stride[24].geometry_frames == [] and stride[28].geometry_frames == [24], "request at 24, complete at 28"
    # next request five decisions after the first (frame 44): the interval's views up to it, every 2nd frame
    assert stride[44].geometry_frames == [24] and stride[48].geometry_frames == list(range(24, 46, 2))
    assert stride[72].geometry_available and not stride[76].geometry_available, "OFF from the distal end on"


def test_loader_evaluation_and_runtime_follow_one_availability_rule():
    """The runtime's worker, driven by a recorded episode's executed states on its frame clock,
    requests and uses exactly the views that the labels (and so the loader) and the evaluation's
    clock give each decision."""
    decisions, _ = _episode()
    stride = [d for d in decisions if not d.is_transition]
    params = LabelParams().geometry
    recorded = recorded_availability(
        [d.step for d in stride], [d.frame_index for d in stride], [d.reconstruction_state for d in stride], params
    )
    assert [list(a.at_decision) for a in recorded] == [d.geometry_frames for d in stride], "labels = the rule"

    w = worker(wait_decisions=params.wait_decisions)
    clock = GeometryClock(params)  # what open-loop evaluation runs on predicted (here: the true) states
    state = OFF
    frames = iter(range(stride[-1].frame_index + 1))
    for d in stride:
        for f in frames:  # the camera: every frame up to the decision's is offered
            w.offer(f, np.zeros((40, 48, 3), np.uint8))
            if f == d.frame_index:
                break
        w.poll(d.step)
        clock.poll(d.step)
        assert w.available == clock.available == tuple(d.geometry_frames), d.frame_index
        if d.reconstruction_state is not state:
            if d.reconstruction_state is ON:
                w.begin_interval(d.frame_index)
                w.offer(d.frame_index, np.zeros((40, 48, 3), np.uint8))
            else:
                w.end_interval()
            state = d.reconstruction_state
        clock.switch(d.frame_index, state)
        w.maybe_submit(d.step, d.frame_index)
        clock.maybe_submit(d.step, d.frame_index)
    assert w.requests == [(r.step, r.frames) for r in clock.requests]
    w.close()


def test_a_request_completes_after_its_wait_and_an_off_switch_cancels_it():
    clock = GeometryClock(GeometryParams(wait_decisions=2))
    clock.switch(8, ON)
    assert clock.maybe_submit(3, 8) is not None and clock.maybe_submit(4, 12) is None, "one request at a time"
    assert clock.poll(4) is None and clock.poll(5) is not None and clock.available == (8,)
    clock.maybe_submit(8, 28)
    clock.switch(32, OFF)
    assert clock.pending is None and clock.available == () and clock.poll(20) is None


def test_override_rows_name_the_override_as_their_label_source():
    decisions, _ = _episode([Box(12, InstanceClass.STENOSIS, 200, 100, 240, 140)])
    by_frame = {d.frame_index: d for d in decisions if not d.is_transition}
    recovery, end = by_frame[12], by_frame[92]
    assert (recovery.motion_action, recovery.action_source) == (MotionAction.BACKWARD, ActionSource.RECOVERY)
    assert recovery.target_source.value == "stenosis", "the target is still named in the reasoning"
    assert (end.motion_action, end.action_source) == (MotionAction.STOP, ActionSource.TERMINATION)
    assert by_frame[8].action_source is ActionSource.TELEOP


@pytest.mark.parametrize(("value", "expected"), [(-48, -40), (-50, -60), (9.9, 0), (10, 20), (0.4, 0), (171, 180)])
def test_reasoning_offsets_are_rounded_to_the_quantum(value, expected):
    assert quantised(value, 20) == expected
    assert quantised(value, 1) == int(np.sign(value) * np.floor(abs(value) + 0.5))


def test_rounded_offsets_make_reasoning_strings_repeat():
    boxes = [Box(f, InstanceClass.STENOSIS, 192 + f % 8, 100, 232 + f % 8, 140) for f in (4, 8)]
    decisions, _ = _episode(boxes)
    texts = {d.reasoning for d in decisions if d.frame_index in (4, 8)}
    assert len(texts) == 1 and "offset (+60, -8) px" not in texts.pop(), "offsets 56 and 52 px both read +60"


def test_report_presence_is_one_rule_for_the_labels_and_the_trial_judge():
    small, large = Box(8, InstanceClass.POLYP, 10, 10, 19, 21), Box(8, InstanceClass.ULCER, 30, 30, 40, 40)
    assert ((small.x1 - small.x0) * (small.y1 - small.y0), (large.x1 - large.x0) * (large.y1 - large.y0)) == (99, 100)
    _, episode = _episode([small, large])
    assert (episode.report_polyp_present, episode.report_ulcer_present) == (False, True), "min_visible_px = 100"

    params = load_params("params.yaml")
    anatomy = build_anatomy(Organ.COLON, OpeningShape.CRESCENT, 1, 1, params.phantom, np.random.default_rng(3))
    table = {i.instance_class: i.instance_id for i in instance_table(anatomy)}
    areas = {table[InstanceClass.POLYP]: 99.0, table[InstanceClass.ULCER]: 100.0}
    truth = [FrameTruth(0, 0.0, {i: int(a) for i, a in areas.items()}, areas, 5.0, False, False)]
    decision = DecisionRecord(1, 0, "", (), "", None, None, MotionAction.STOP, None, None, OFF, False, False, {}, 0.0)
    result = EpisodeResult(
        [decision], 1, EpisodeEnd.MAX_DECISIONS, EpisodeReport(False, True, False, OpeningShape.NOT_OBSERVABLE), [], []
    )
    verdict = judge_trial(result, truth, anatomy, params.labels.min_visible_px)
    assert (verdict.truth.polyp, verdict.truth.ulcer) == (False, True)


def test_mask_outlines_are_in_continuous_coordinates():
    mask = np.zeros((40, 60), bool)
    mask[10:20, 5:25] = True  # covers x in [5, 25], y in [10, 20]: centre (15, 15)
    for flipped, centre_x in ((mask, 15.0), (mask[:, ::-1], 60 - 15.0)):
        polygon = mask_polygon(flipped)
        annotation = InstanceAnnotation(
            annotation_id="a",
            recording_id=REC,
            frame_index=0,
            instance_class=InstanceClass.POLYP,
            track_id=0,
            polygon=polygon.tolist(),
            source="test",
        )
        (hull,) = convex_hulls([annotation])
        assert (hull.centroid_x, hull.centroid_y) == (centre_x, 15.0), "a flip maps the centroid exactly"
        np.testing.assert_array_equal(polygon_mask(polygon, 40, 60), flipped)


def test_every_training_target_must_fit_the_decoding_budget():
    decisions, _ = _episode([Box(f, InstanceClass.STENOSIS, 200, 100, 240, 140) for f in range(4, 40, 4)])
    fields = ("reasoning", "navigation_state", "safety_constraint", "opening_shape", "motion_action")
    outputs = [DecisionOutput(*(getattr(d, f) for f in fields), d.reconstruction_action) for d in decisions]
    tokenizer = train_tokenizer(map(format_output, outputs), 1024)  # as build-backbone learns it
    longest = check_token_budget(tokenizer, decisions, 192)
    assert 0 < longest <= 192
    named = r"episode rec-l-original, step \d+ \(frame \d+\): the target is \d+ tokens"
    with pytest.raises(TrainingError, match=named):
        check_token_budget(tokenizer, decisions, longest - 1)
