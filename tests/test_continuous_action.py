"""The continuous-to-discrete action rule of the pi0.5-style baseline: deadband, cosine, ties."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.rules.continuous_action import MOVING, choose_deadband, nearest_action, nearest_actions
from pipeline.rules.motor_command import MOTOR_COMMANDS, motor_command
from schemas.vocab import MotionAction

A = MotionAction


def test_each_canonical_vector_maps_to_its_own_action_at_any_scale():
    for action in MOVING:
        for scale in (0.3, 1.0, 7.0):
            assert nearest_action(np.array(motor_command(action)) * scale, tau=0.1) is action
    assert nearest_action(MOTOR_COMMANDS[A.STOP], tau=0.1) is A.STOP


def test_below_the_deadband_is_stop_and_at_it_is_not():
    forward = np.array(motor_command(A.FORWARD), dtype=float)
    length = np.linalg.norm(forward)
    assert nearest_action(forward * 0.2, tau=0.2 * length + 1e-9) is A.STOP
    assert nearest_action(forward * 0.2, tau=0.2 * length - 1e-9) is A.FORWARD
    assert nearest_action(np.zeros(4), tau=0.0) is MOVING[0], "no deadband: a zero vector has no direction"


def test_cosine_picks_the_closest_direction_not_the_largest_component():
    # mostly right with a little up: right (cos 0.97) beats up_right (cos 0.86)
    assert nearest_action([1.0, 0.25, 0.0, 0.0], tau=0.05) is A.RIGHT
    # up and right alike: the diagonal
    assert nearest_action([0.9, 1.0, 0.0, 0.0], tau=0.05) is A.UP_RIGHT
    # the axial motors against each other advance; with them together (no net drive) nothing matches well
    assert nearest_action([0.0, 0.0, 0.8, -0.7], tau=0.05) is A.FORWARD
    assert nearest_action([0.0, 0.0, -0.8, 0.9], tau=0.05) is A.BACKWARD
    # a steering command with some axial drive stays a steering action when steering dominates
    assert nearest_action([0.0, -1.0, 0.3, -0.3], tau=0.05) is A.DOWN


def test_ties_go_to_the_earlier_action_in_the_vocabulary():
    # exactly between right and up_right in angle: cos(right) = cos(up_right)
    t = np.tan(np.pi / 8)  # the bisector of 0 and 45 degrees
    tied = [1.0, t, 0.0, 0.0]
    order = list(MotionAction)
    expected = min((A.RIGHT, A.UP_RIGHT), key=order.index)
    assert nearest_action(tied, tau=0.05) is expected
    # a vector between forward and a steering direction at equal cosine
    between = np.array(motor_command(A.LEFT), float) / 1.0 + np.array(motor_command(A.FORWARD), float) / np.sqrt(2)
    expected = min((A.LEFT, A.FORWARD), key=order.index)
    assert nearest_action(between, tau=0.05) is expected


def test_batches_match_one_by_one():
    rng = np.random.default_rng(3)
    vectors = rng.normal(size=(200, 4))
    assert nearest_actions(vectors, 0.8) == [nearest_action(v, 0.8) for v in vectors]


def test_the_deadband_is_chosen_on_validation_labels():
    forward = np.array(motor_command(A.FORWARD), float)
    vectors = np.stack([forward * 0.05, forward * 0.1, forward * 0.8, forward * 1.0])
    labels = [A.STOP, A.STOP, A.FORWARD, A.FORWARD]
    tau = choose_deadband(vectors, labels, [0.0, 0.1, 0.2, 0.5, 2.0])
    assert tau == 0.2, "0.2 and 0.5 both separate them; the smaller wins"
    assert nearest_actions(vectors, tau) == labels
    with pytest.raises(ValueError, match="as many labels as vectors"):
        choose_deadband(vectors, labels[:2], [0.1])
    with pytest.raises(ValueError, match="at least one"):
        choose_deadband(vectors, labels, [])
