"""The labelling rules of SPEC §3.5-3.12, each checked against hand-worked cases."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from pipeline.config import LabelParams
from pipeline.core.labelling import label_episode, sample_frames
from pipeline.rules.action import labelled_action, motion_action, steering_offset
from pipeline.rules.lesion_memory import LesionMemory
from pipeline.rules.opening_shape import OpeningShapeError, episode_opening_shape, step_opening_shape
from pipeline.rules.reasoning import spatial_word
from pipeline.rules.reconstruction import executed_state, reconstruction_command, transition_command
from pipeline.rules.safety import safety_constraint
from pipeline.rules.timeline import TimelineError, episode_timeline, navigation_state, recovery_at
from schemas.vocab import (
    STEERING_ACTIONS,
    ActionSource,
    EventType,
    InstanceClass,
    LesionClass,
    MotionAction,
    NavigationState,
    OpeningShape,
    ReconstructionAction,
    ReconstructionState,
    RecoveryKind,
    SafetyConstraint,
    TargetSource,
    Termination,
)
from tests.label_fixtures import Box, event, inputs, timeline_events

FRAMES = [3, 10, 20, 30, 40, 44, 50]  # usable, confirm, recon start, entry, distal, recon stop, termination
N = NavigationState


def test_navigation_state_follows_the_timeline():
    t = episode_timeline("ep", timeline_events(FRAMES))
    expected = {
        2: None,
        3: N.EXPLORE_LUMEN,
        9: N.EXPLORE_LUMEN,
        10: N.ALIGN_STENOSIS,
        20: N.PREPARE_STENOSIS_ENTRY,
        29: N.PREPARE_STENOSIS_ENTRY,
        30: N.TRAVERSE_STENOSIS,
        39: N.TRAVERSE_STENOSIS,
        40: N.CONFIRM_STENOSIS_END,
        49: N.CONFIRM_STENOSIS_END,
        50: N.COMPLETED,
        80: N.COMPLETED,
    }
    assert {f: navigation_state(t, f) for f in expected} == expected
    no_distal = episode_timeline("ep", timeline_events([3, 10, 20, 30, 44, 50], distal=False))
    assert navigation_state(no_distal, 43) is N.TRAVERSE_STENOSIS
    assert navigation_state(no_distal, 44) is N.CONFIRM_STENOSIS_END
    aborted = episode_timeline("ep", timeline_events(FRAMES, outcome=Termination.INCOMPLETE))
    assert navigation_state(aborted, 50) is N.TERMINATED


@pytest.mark.parametrize(
    "events, needles",
    [
        (timeline_events(FRAMES)[1:], ["episode ep", "missing required event(s): usable_view"]),
        (
            timeline_events(FRAMES) + [event(EventType.STENOSIS_ENTRY, 33)],
            ["duplicated stenosis_entry: stenosis_entry@30 and stenosis_entry@33"],
        ),
        (
            timeline_events([3, 25, 20, 30, 40, 44, 50]),
            ["out of order: reconstruction_start@20 comes before stenosis_confirmation@25"],
        ),
        (
            timeline_events(FRAMES, recoveries=((1, 4, RecoveryKind.WALL_PROXIMITY),)),
            ["recovery recovery@1-4 lies outside"],
        ),
        (
            timeline_events(
                FRAMES, recoveries=((5, 9, RecoveryKind.WALL_PROXIMITY), (9, 12, RecoveryKind.POOR_VISIBILITY))
            ),
            ["recovery intervals overlap: recovery@5-9 and recovery@9-12"],
        ),
    ],
)
def test_invalid_timelines_name_the_episode_and_events(events, needles):
    with pytest.raises(TimelineError) as error:
        episode_timeline("ep", events)
    for needle in needles:
        assert needle in str(error.value)


@pytest.mark.parametrize(
    "dx, dy, action",
    [
        (0, 0, "forward"),
        (40, -40, "forward"),
        (41, 0, "right"),
        (-41, 0, "left"),
        (0, 41, "down"),
        (0, -41, "up"),
        (50, -60, "up_right"),
        (-50, 60, "down_left"),
        (-90, -90, "up_left"),
        (90, 90, "down_right"),
    ],
)
def test_motion_action_rule(dx, dy, action):
    assert motion_action(dx, dy, 40) is MotionAction(action)


def test_overrides_take_priority_and_name_their_label_source():
    teleop, stenosis, lumen = MotionAction.LEFT, TargetSource.STENOSIS, TargetSource.LUMEN
    rule = functools.partial(labelled_action, teleop=teleop, tau_a=40)
    assert rule((100, 0), stenosis, recovering=True, terminated=True) == (MotionAction.STOP, ActionSource.TERMINATION)
    assert rule((100, 0), lumen, recovering=True, terminated=False) == (MotionAction.BACKWARD, ActionSource.RECOVERY)
    assert rule((100, 0), stenosis, recovering=False, terminated=False) == (MotionAction.RIGHT, ActionSource.STENOSIS)
    assert rule((0, -50), lumen, recovering=False, terminated=False) == (MotionAction.UP, ActionSource.LUMEN)
    assert rule(None, TargetSource.TELEOP, recovering=False, terminated=False) == (teleop, ActionSource.TELEOP)


def test_a_steering_command_answers_an_offset_that_the_rule_maps_back():
    for action in MotionAction:
        offset = steering_offset(action, 40)
        assert (offset is None) == (action not in STEERING_ACTIONS)
        if offset is not None:
            assert motion_action(*offset, 40) is action and max(map(abs, offset)) == 80


def test_reconstruction_command_and_state():
    on, off = ReconstructionState.ON, ReconstructionState.OFF
    assert reconstruction_command(off, on) is ReconstructionAction.ACTIVATE_3D, "exactly where s^r switches ON"
    assert reconstruction_command(on, off) is ReconstructionAction.DEACTIVATE_3D
    assert reconstruction_command(on, on) is reconstruction_command(off, off) is ReconstructionAction.NO_CHANGE
    t = episode_timeline("ep", timeline_events([3, 10, 21, 30, 40, 44, 50]))
    assert transition_command(t, 21) is ReconstructionAction.ACTIVATE_3D, "the reconstruction-start frame"
    assert transition_command(t, 44) is ReconstructionAction.DEACTIVATE_3D, "the reconstruction-stop frame"
    assert transition_command(t, 10) is None and transition_command(t, 30) is None, "no other event's frame"
    assert executed_state(off, N.ALIGN_STENOSIS) is off and executed_state(on, N.ALIGN_STENOSIS) is on
    assert executed_state(off, N.PREPARE_STENOSIS_ENTRY) is on and executed_state(off, N.TRAVERSE_STENOSIS) is on
    for state in (N.CONFIRM_STENOSIS_END, N.COMPLETED, N.TERMINATED):
        assert executed_state(on, state) is off


def test_safety_constraint_priority_and_polyp_distance():
    polyp = np.array([[100, 10], [120, 10], [120, 30], [100, 30]], float)  # 20 px above the path y = 50
    centre, target = (50.0, 50.0), (150.0, 50.0)
    assert safety_constraint(None, [polyp], centre, target, 20.0) is SafetyConstraint.AVOID_POLYP_CONTACT
    assert safety_constraint(None, [polyp], centre, target, 19.0) is SafetyConstraint.NONE
    assert safety_constraint(None, [polyp], centre, None, 50.0) is SafetyConstraint.NONE, "only the centre: 53.9 px"
    assert (
        safety_constraint(RecoveryKind.WALL_PROXIMITY, [polyp], centre, target, 20)
        is SafetyConstraint.KEEP_WALL_CLEARANCE
    )
    assert safety_constraint(RecoveryKind.POOR_VISIBILITY, [], centre, target, 20) is (
        SafetyConstraint.WITHDRAW_POOR_VISIBILITY
    )


def test_memory_writes_on_first_sighting_and_on_a_larger_view():
    memory = LesionMemory(write_margin=0.25)
    polyp = LesionClass.POLYP
    seq = [{}, {polyp: 100.0}, {polyp: 120.0}, {polyp: 151.0}, {}, {polyp: 160.0}, {polyp: 201.0}]
    writes = [memory.observe(areas)[1][polyp] for areas in seq]
    assert writes == [False, True, False, True, False, False, True], "best so far: 100, 120, 151, 151, 160"
    present, write = memory.labels({LesionClass.ULCER: 5.0})
    assert present[LesionClass.ULCER] and write[LesionClass.ULCER] and not present[polyp]
    assert LesionClass.ULCER not in memory.best, "labels() does not advance the memory"


def test_opening_shape_rules():
    assert episode_opening_shape("ep", [None, OpeningShape.SLIT_LIKE]) is OpeningShape.SLIT_LIKE
    with pytest.raises(OpeningShapeError, match="episode ep: conflicting opening shapes: circular"):
        episode_opening_shape("ep", [OpeningShape.CIRCULAR, OpeningShape.IRREGULAR])
    with pytest.raises(OpeningShapeError, match="episode ep: no stenosis"):
        episode_opening_shape("ep", [None])
    assert step_opening_shape(OpeningShape.CRESCENT, False) is OpeningShape.NOT_OBSERVABLE


@pytest.mark.parametrize(
    "dx, dy, word",
    [
        (0, 0, "centre"),
        (-60, 0, "left side"),
        (60, 0, "right side"),
        (0, -40, "upper side"),
        (0, 40, "lower side"),
        (-60, -40, "upper-left"),
        (60, 40, "lower-right"),
        (48, 0, "centre"),
    ],
)
def test_spatial_words(dx, dy, word):
    assert spatial_word(dx, dy, 320, 256, 0.15) == word


def test_samples_start_at_the_usable_view_and_add_reconstruction_transitions():
    t = episode_timeline("ep", timeline_events([5, 10, 21, 30, 41, 46, 50]))
    frames = sample_frames(t, 56, 4)
    assert frames[0] == (8, False), "no decision before the usable view"
    assert [f for f, transition in frames if transition] == [21, 46], "reconstruction start and stop only"
    assert all(f % 4 == 0 for f, transition in frames if not transition)


def test_an_episode_end_to_end():
    events = timeline_events(FRAMES, recoveries=((12, 17, RecoveryKind.POOR_VISIBILITY),))
    boxes = [
        Box(8, InstanceClass.LUMEN, 100, 60, 140, 100),
        Box(8, InstanceClass.POLYP, 165, 140, 185, 160),
        Box(8, InstanceClass.ULCER, 280, 200, 300, 220),
        Box(24, InstanceClass.STENOSIS, 230, 20, 270, 60, needs_review=True),
        Box(24, InstanceClass.LUMEN, 0, 0, 320, 256),
    ]
    decisions, episode = label_episode(inputs(60, events, boxes), LabelParams())
    by_frame = {(d.frame_index, d.is_transition): d for d in decisions}
    d8 = by_frame[(8, False)]
    assert (d8.target_source.value, d8.motion_action, d8.target_cx) == ("lumen", MotionAction.UP, 120.0), "dx = -40"
    assert d8.lesion_present_polyp and d8.write_polyp and not d8.lesion_present_stenosis
    assert d8.safety_constraint is SafetyConstraint.AVOID_POLYP_CONTACT
    assert "a polyp at the centre; an ulcer at the lower-right" in d8.reasoning
    assert "the lumen at the upper side, offset (-40, -40) px" in d8.reasoning, "rounded to 20 px"
    d12 = by_frame[(12, False)]
    assert d12.motion_action is MotionAction.BACKWARD
    assert d12.safety_constraint is SafetyConstraint.WITHDRAW_POOR_VISIBILITY
    assert d12.target_source.value == "teleop" and d12.target_cx is None
    d24 = by_frame[(24, False)]
    assert d24.target_source.value == "stenosis" and d24.motion_action is MotionAction.UP_RIGHT
    assert d24.needs_review and d24.geometry_available and d24.opening_shape is OpeningShape.CRESCENT
    assert d24.reconstruction_state_prev is ReconstructionState.ON
    assert by_frame[(20, False)].reconstruction_action is ReconstructionAction.ACTIVATE_3D
    assert by_frame[(40, False)].reconstruction_action is ReconstructionAction.DEACTIVATE_3D, "distal end: OFF"
    assert by_frame[(44, False)].reconstruction_action is ReconstructionAction.NO_CHANGE
    assert by_frame[(52, False)].motion_action is MotionAction.STOP
    assert by_frame[(52, False)].navigation_state is N.COMPLETED
    assert by_frame[(40, False)].geometry_available, "s^r before it is ON"
    assert not by_frame[(44, False)].geometry_available
    assert (episode.report_polyp_present, episode.report_ulcer_present, episode.report_stenosis_present) == (
        True,
        True,
        True,
    )
    assert episode.first_decision_frame == 4 and episode.n_steps == sum(not d.is_transition for d in decisions)
    assert recovery_at(episode_timeline("ep", events), 17) is RecoveryKind.POOR_VISIBILITY


def test_safety_with_several_polyps_of_different_outlines():
    far = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]
    near = [[50.0, 50.0], [60.0, 50.0], [60.0, 60.0], [50.0, 60.0]]
    centre, target = (100.0, 100.0), (55.0, 55.0)
    assert safety_constraint(None, [far, near], centre, target, 24) is SafetyConstraint.AVOID_POLYP_CONTACT
    assert safety_constraint(None, [far], centre, target, 24) is SafetyConstraint.NONE


def test_named_instances_reads_back_the_reasoning_template():
    from pipeline.rules.reasoning import SeenInstance, named_instances, named_target, reasoning_text

    seen = [SeenInstance(InstanceClass.POLYP, -60, -50), SeenInstance(InstanceClass.ULCER, 0, 0)]
    text = reasoning_text(
        seen,
        TargetSource.STENOSIS,
        (3.0, -2.0),
        NavigationState.ALIGN_STENOSIS,
        SafetyConstraint.NONE,
        MotionAction.FORWARD,
        320,
        256,
        0.15,
        20,
    )
    assert named_instances(text) == {InstanceClass.POLYP, InstanceClass.ULCER, InstanceClass.STENOSIS}
    explore, forward = NavigationState.EXPLORE_LUMEN, MotionAction.FORWARD
    empty = reasoning_text([], TargetSource.TELEOP, None, explore, SafetyConstraint.NONE, forward, 320, 256, 0.15, 20)
    assert named_instances(empty) == set(), "'no polyp or ulcer in view' names nothing"
    assert named_instances("free text about a polyp") == set()
    assert named_target(text) == "stenosis" and named_target(empty) == named_target("free text") == "none"
    lumen = reasoning_text(
        seen, TargetSource.LUMEN, (40.0, 0.0), explore, SafetyConstraint.NONE, forward, 320, 256, 0.15, 20
    )
    assert named_target(lumen) == "lumen" and InstanceClass.POLYP in named_instances(lumen)


def test_lesion_clauses_span_the_observations_polyps_and_ulcers_and_nothing_else():
    from pipeline.rules.reasoning import SeenInstance, lesion_clauses, reasoning_text

    explore, none, forward = NavigationState.EXPLORE_LUMEN, SafetyConstraint.NONE, MotionAction.FORWARD
    seen = [SeenInstance(InstanceClass.ULCER, 0, 0), SeenInstance(InstanceClass.POLYP, 90, 0)]
    cases = [
        (seen, TargetSource.STENOSIS, (3.0, -2.0), "a polyp at the right side; an ulcer at the centre"),
        (seen, TargetSource.LUMEN, (40.0, 0.0), "a polyp at the right side; an ulcer at the centre"),
        (seen[:1], TargetSource.TELEOP, None, "an ulcer at the centre"),
        ([], TargetSource.TELEOP, None, "no polyp or ulcer in view"),
    ]
    for instances, source, offset, clauses in cases:
        text = reasoning_text(instances, source, offset, explore, none, forward, 320, 256, 0.15, 20)
        start, end = lesion_clauses(text)
        assert text[start:end] == clauses
    assert lesion_clauses("") is None and lesion_clauses("Observation: a polyp somewhere.") is None
