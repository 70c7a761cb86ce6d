"""Properties of the labels (hypothesis): causality, determinism, mirror symmetry."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pipeline.config import LabelParams
from pipeline.core.labelling import label_episode
from schemas.records import Decision
from schemas.tables import write_table
from schemas.vocab import InstanceClass, MotionAction, RecoveryKind
from tests.label_fixtures import Box, inputs, timeline_events

W, H = 320, 256
PARAMS = LabelParams()
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FLIP = {"left": "right", "right": "left", "up": "down", "down": "up", "upper": "lower", "lower": "upper"}


@st.composite
def episodes(draw):
    n = draw(st.integers(30, 90))
    frames = sorted(draw(st.lists(st.integers(0, n - 1), min_size=7, max_size=7)))
    usable, term = frames[0], frames[-1]
    recoveries = []
    for _ in range(draw(st.integers(0, 2))):
        start = draw(st.integers(usable, term))
        recoveries.append((start, draw(st.integers(start, min(term, start + 10))), draw(st.sampled_from(RecoveryKind))))
    recoveries.sort()
    assume(all(b[0] > a[1] for a, b in zip(recoveries, recoveries[1:])))
    box = st.builds(
        lambda f, c, x, y, w, h, r: Box(f, c, x, y, min(W, x + w), min(H, y + h), r),
        st.integers(0, n - 1),
        st.sampled_from(InstanceClass),
        st.integers(0, W - 2),
        st.integers(0, H - 2),
        st.integers(1, 120),
        st.integers(1, 120),
        st.booleans(),
    )
    boxes = draw(st.lists(box, max_size=40))
    actions = draw(st.lists(st.sampled_from(MotionAction), min_size=n, max_size=n))
    return n, frames, tuple(recoveries), boxes, actions


def _label(n, frames, recoveries, boxes, actions):
    events = timeline_events(frames, recoveries=recoveries)
    return label_episode(inputs(n, events, boxes, actions, W, H), PARAMS)[0]


@SETTINGS
@given(episodes(), st.data())
def test_labels_at_a_step_never_depend_on_later_annotations(episode, data):
    n, frames, recoveries, boxes, actions = episode
    cut = data.draw(st.integers(0, n - 1), label="cut")
    later_boxes = data.draw(
        st.lists(
            st.builds(
                lambda f, x, y: Box(f, InstanceClass.POLYP, x, y, x + 30, y + 30),
                st.integers(cut + 1, n + 1),
                st.integers(0, W - 31),
                st.integers(0, H - 31),
            ),
            max_size=10,
        ),
        label="later",
    )
    changed_boxes = [b for b in boxes if b.frame <= cut] + [b for b in later_boxes if b.frame < n]
    changed_actions = actions[: cut + 1] + [MotionAction.STOP] * (n - cut - 1)
    changed_recoveries = tuple(r for r in recoveries if r[0] <= cut)
    before = [d for d in _label(n, frames, recoveries, boxes, actions) if d.frame_index <= cut]
    after = [d for d in _label(n, frames, changed_recoveries, changed_boxes, changed_actions) if d.frame_index <= cut]
    assert before == after


@SETTINGS
@given(episodes())
def test_same_inputs_give_byte_identical_tables(episode):
    with tempfile.TemporaryDirectory() as tmp:
        paths = [Path(tmp) / f"{i}.parquet" for i in range(2)]
        for path in paths:
            write_table(_label(*episode), Decision, path)
        assert paths[0].read_bytes() == paths[1].read_bytes()


def _flip_action(action: MotionAction, axis: str) -> MotionAction:
    words = action.value.split("_")
    keep = {"x": ("up", "down"), "y": ("left", "right")}[axis]
    return MotionAction("_".join(w if w in keep or w not in FLIP else FLIP[w] for w in words))


def _flip_text(text: str, axis: str) -> str:
    words = ("left", "right") if axis == "x" else ("up", "down", "upper", "lower")
    text = re.sub(r"\b(" + "|".join(words) + r")\b", lambda m: FLIP[m.group(1)], text)
    index = 0 if axis == "x" else 1

    def negate(match: re.Match) -> str:
        values = [int(match.group(1)), int(match.group(2))]
        values[index] = -values[index]
        return f"offset ({values[0]:+d}, {values[1]:+d}) px"

    text = re.sub(r"offset \(([+-]\d+), ([+-]\d+)\) px", negate, text)
    head, _, rest = text.partition(". Interpretation")
    observation = head.removeprefix("Observation: ").split("; ")
    return "Observation: " + "; ".join(sorted(observation[:-1]) + observation[-1:]) + ". Interpretation" + rest


def _unique_targets(boxes: list[Box]) -> bool:
    """Each frame's largest stenosis and lumen is unique: a tie has no mirror-symmetric winner."""
    areas: dict[tuple[int, InstanceClass], list[int]] = {}
    for b in boxes:
        if b.cls in (InstanceClass.STENOSIS, InstanceClass.LUMEN):
            areas.setdefault((b.frame, b.cls), []).append((b.x1 - b.x0) * (b.y1 - b.y0))
    return all(a.count(max(a)) == 1 for a in areas.values())


def _flip_box(b: Box, axis: str) -> Box:
    if axis == "x":
        return Box(b.frame, b.cls, W - b.x1, b.y0, W - b.x0, b.y1, b.needs_review)
    return Box(b.frame, b.cls, b.x0, H - b.y1, b.x1, H - b.y0, b.needs_review)


@SETTINGS
@given(episodes(), st.sampled_from(["x", "y"]))
def test_mirrored_inputs_give_mirrored_actions_and_words(episode, axis):
    n, frames, recoveries, boxes, actions = episode
    assume(_unique_targets(boxes))
    original = _label(n, frames, recoveries, boxes, actions)
    mirrored = _label(
        n, frames, recoveries, [_flip_box(b, axis) for b in boxes], [_flip_action(a, axis) for a in actions]
    )
    assert len(original) == len(mirrored)
    for a, b in zip(original, mirrored):
        assert b.motion_action is _flip_action(a.motion_action, axis)
        assert b.reasoning == _flip_text(a.reasoning, axis)
        if axis == "x" and a.target_cx is not None:
            assert b.target_cx == W - a.target_cx
        assert (a.navigation_state, a.safety_constraint, a.write_polyp) == (
            b.navigation_state,
            b.safety_constraint,
            b.write_polyp,
        )
