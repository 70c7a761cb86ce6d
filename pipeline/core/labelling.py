"""Labelling of one episode (SPEC §3.5-3.13): per-decision labels and the report targets.

For each episode, decisions are every ``labels.stride``-th frame from the usable-view
boundary on (step k on 0-based frame stride*(k-1)), plus a transition sample on the
reconstruction-start and -stop frames when they are off the stride. Each label at a sample
uses only the hulls and events at or before its frame: the lesion memory and the executed
reconstruction state advance with the stride decisions, and transition samples read them
without advancing. The reconstruction command is the switch of the executed state (rule 8),
geometry follows :mod:`pipeline.rules.geometry` (rule 11) and the report's presence
:func:`pipeline.rules.report.present_classes` (rule 13). Used by the labels and augment
stages, the audit, provenance and the runtime's expert.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import LabelParams, params_hash
from pipeline.rules import RULE_VERSION
from pipeline.rules.action import centre_offset, image_centre, labelled_action
from pipeline.rules.geometry import recorded_availability
from pipeline.rules.lesion_memory import LesionMemory
from pipeline.rules.opening_shape import episode_opening_shape, step_opening_shape
from pipeline.rules.reasoning import SeenInstance, reasoning_text
from pipeline.rules.reconstruction import executed_state, reconstruction_command, transition_command
from pipeline.rules.report import present_classes
from pipeline.rules.safety import safety_constraint
from pipeline.rules.timeline import ORDER, Timeline, episode_timeline, navigation_state, recovery_at
from schemas.records import Decision, Episode, Event, FrameRecord, Hull, InstanceAnnotation, RecordingMetadata
from schemas.tables import read_records
from schemas.vocab import (
    ORIGINAL,
    ActionSource,
    InstanceClass,
    LesionClass,
    MotionAction,
    NavigationState,
    ReconstructionState,
    RecoveryKind,
    ReviewStatus,
    SafetyConstraint,
    TargetSource,
)


@dataclass(frozen=True)
class EpisodeInputs:
    """Everything one episode's labels depend on."""

    metadata: RecordingMetadata
    events: Sequence[Event]
    hulls: Sequence[Hull]
    commands: Sequence[FrameRecord]
    opening_shapes: Sequence[InstanceAnnotation]  # the episode's stenosis annotations


def episode_id(recording_id: str, variant: str = ORIGINAL) -> str:
    return f"{recording_id}-{variant}"


def sample_frames(timeline: Timeline, frame_count: int, stride: int) -> list[tuple[int, bool]]:
    """(frame, is_transition) of every labelled sample, in frame order: the stride decisions, and
    the reconstruction-start and -stop frames off the stride (SPEC §3.8: no other event's)."""
    first = -(-timeline.usable_view // stride) * stride
    samples = [(f, False) for f in range(first, frame_count, stride)]
    events = {timeline.reconstruction_start, timeline.reconstruction_stop}
    samples += [(f, True) for f in sorted(events) if f % stride and first <= f < frame_count]
    return sorted(samples)


def _largest(hulls: Sequence[Hull], cls: InstanceClass) -> Hull | None:
    of_class = [h for h in hulls if h.instance_class is cls]
    return max(of_class, key=lambda h: (h.area, h.annotation_id)) if of_class else None


@dataclass(frozen=True)
class FrameLabels:
    """The labels of one frame that follow from its hulls alone (with the episode's recovery,
    termination and logged command): shared by this stage and the robot trials' expert."""

    target: Hull | None  # the largest stenosis hull, else the largest lumen hull
    target_source: TargetSource
    offset: tuple[float, float] | None  # target centroid minus the image centre, px
    action: MotionAction
    action_source: ActionSource
    safety: SafetyConstraint
    areas: dict[LesionClass, float]  # the largest visible hull area per lesion class
    seen: list[SeenInstance]


def frame_labels(
    hulls: Sequence[Hull],
    teleop: MotionAction,
    recovery: RecoveryKind | None,
    terminated: bool,
    width: int,
    height: int,
    params: LabelParams,
) -> FrameLabels:
    """Target, motion action (SPEC §3.7), safety constraint (§3.9), lesion areas (§3.10) and
    the instances the reasoning names (§3.12) of one frame's hulls, sorted by annotation id."""
    centre = image_centre(width, height)
    target = _largest(hulls, InstanceClass.STENOSIS) or _largest(hulls, InstanceClass.LUMEN)
    source = TargetSource(target.instance_class.value) if target else TargetSource.TELEOP
    offset = centre_offset(target.centroid_x, target.centroid_y, width, height) if target else None
    action, action_source = labelled_action(offset, source, teleop, recovery is not None, terminated, params.tau_a)
    polyps = [h for h in hulls if h.instance_class is InstanceClass.POLYP]
    safety = safety_constraint(
        recovery,
        [h.hull for h in polyps],
        centre,
        (target.centroid_x, target.centroid_y) if target else None,
        params.polyp_margin_px,
    )
    areas = {
        LesionClass(h.instance_class.value): h.area
        for h in sorted(hulls, key=lambda h: h.area)
        if h.instance_class is not InstanceClass.LUMEN
    }
    seen = [SeenInstance(h.instance_class, h.centroid_x - centre[0], h.centroid_y - centre[1]) for h in hulls]
    return FrameLabels(target, source, offset, action, action_source, safety, areas, seen)


@dataclass(frozen=True)
class _Sample:
    frame: int
    is_transition: bool
    navigation: NavigationState
    hulls: list[Hull]
    labels: FrameLabels
    state_prev: ReconstructionState  # s^r of the stride decision before
    state: ReconstructionState  # s^r as this sample's navigation state sets it


def _samples(inputs: EpisodeInputs, timeline: Timeline, params: LabelParams) -> list[_Sample]:
    """Every sample's frame labels and executed states; transition samples do not advance s^r."""
    meta = inputs.metadata
    hulls_at: dict[int, list[Hull]] = defaultdict(list)
    for h in inputs.hulls:
        hulls_at[h.frame_index].append(h)
    teleop = {c.frame_index: c.action for c in inputs.commands}
    state = ReconstructionState.OFF
    samples = []
    for frame, is_transition in sample_frames(timeline, meta.frame_count, params.stride):
        nav = navigation_state(timeline, frame)
        hulls = sorted(hulls_at.get(frame, []), key=lambda h: h.annotation_id)
        recovery = recovery_at(timeline, frame)
        terminated = frame >= timeline.termination
        fl = frame_labels(hulls, teleop[frame], recovery, terminated, meta.width, meta.height, params)
        new_state = executed_state(state, nav)
        samples.append(_Sample(frame, is_transition, nav, hulls, fl, state, new_state))
        if not is_transition:
            state = new_state
    return samples


def _geometry(samples: Sequence[_Sample], params: LabelParams, variant: str) -> list[tuple[int, ...]]:
    """Per sample, the frames of the point maps it uses (SPEC §3.11): the geometry rule over the
    stride decisions' executed states; a transition sample sees what the stride decision before
    it left. Augmented variants have no point maps."""
    if variant != ORIGINAL:
        return [()] * len(samples)
    stride = [s for s in samples if not s.is_transition]
    availability = recorded_availability(
        [s.frame // params.stride + 1 for s in stride],
        [s.frame for s in stride],
        [s.state for s in stride],
        params.geometry,
    )
    out, last = [], ()
    by_frame = dict(zip((s.frame for s in stride), availability))
    for s in samples:
        if s.is_transition:
            out.append(last)
        else:
            out.append(by_frame[s.frame].at_decision)
            last = by_frame[s.frame].after
    return out


def label_episode(
    inputs: EpisodeInputs, params: LabelParams, variant: str = ORIGINAL
) -> tuple[list[Decision], Episode]:
    """The decisions and the episode record of one episode."""
    meta = inputs.metadata
    eid = episode_id(meta.recording_id, variant)
    timeline = episode_timeline(eid, inputs.events)
    shape = episode_opening_shape(eid, (a.opening_shape for a in inputs.opening_shapes))
    width, height = meta.width, meta.height
    digest = params_hash(params)
    memory = LesionMemory(params.write_margin)
    samples = _samples(inputs, timeline, params)
    decisions = []
    for s, geometry in zip(samples, _geometry(samples, params, variant)):
        fl = s.labels
        target = fl.target
        present, write = memory.labels(fl.areas) if s.is_transition else memory.observe(fl.areas)
        command = (
            transition_command(timeline, s.frame) if s.is_transition else reconstruction_command(s.state_prev, s.state)
        )
        decisions.append(
            Decision(
                episode_id=eid,
                recording_id=meta.recording_id,
                variant=variant,
                step=s.frame // params.stride + 1,
                frame_index=s.frame,
                is_transition=s.is_transition,
                image_width=width,
                image_height=height,
                target_source=fl.target_source,
                target_cx=target.centroid_x if target else None,
                target_cy=target.centroid_y if target else None,
                motion_action=fl.action,
                action_source=fl.action_source,
                navigation_state=s.navigation,
                safety_constraint=fl.safety,
                reconstruction_action=command,
                reconstruction_state_prev=s.state_prev,
                reconstruction_state=s.state,
                geometry_available=bool(geometry),
                geometry_frames=list(geometry),
                opening_shape=step_opening_shape(shape, bool(geometry)),
                reasoning=reasoning_text(
                    fl.seen,
                    fl.target_source,
                    fl.offset,
                    s.navigation,
                    fl.safety,
                    fl.action,
                    width,
                    height,
                    params.centre_fraction,
                    params.offset_quantum_px,
                ),
                lesion_present_polyp=present[LesionClass.POLYP],
                lesion_present_ulcer=present[LesionClass.ULCER],
                lesion_present_stenosis=present[LesionClass.STENOSIS],
                write_polyp=write[LesionClass.POLYP],
                write_ulcer=write[LesionClass.ULCER],
                write_stenosis=write[LesionClass.STENOSIS],
                needs_review=any(h.needs_review for h in s.hulls),
                rule_version=RULE_VERSION,
                params_hash=digest,
                source_annotation_ids=[h.annotation_id for h in s.hulls],
            )
        )
    present = present_classes((s.labels.areas for s in samples if not s.is_transition), params.min_visible_px)
    episode = Episode(
        episode_id=eid,
        recording_id=meta.recording_id,
        organ=meta.organ,
        variant=variant,
        frame_count=meta.frame_count,
        first_decision_frame=decisions[0].frame_index,
        n_steps=sum(not d.is_transition for d in decisions),
        termination=timeline.outcome,
        opening_shape=shape,
        report_polyp_present=LesionClass.POLYP in present,
        report_ulcer_present=LesionClass.ULCER in present,
        report_stenosis_present=LesionClass.STENOSIS in present,
        needs_review=any(h.needs_review for h in inputs.hulls),
        events=sorted(
            inputs.events,
            key=lambda e: (e.frame_index, ORDER.index(e.event_type) if e.event_type in ORDER else len(ORDER)),
        ),
    )
    return decisions, episode


def read_episode_inputs(metadata: RecordingMetadata, hulls: Path, review_dir: Path, ingest_dir: Path) -> EpisodeInputs:
    """One recording's label inputs, reading only its rows of each table."""
    where = {"recording_id": metadata.recording_id}
    stenosis = [
        a
        for a in read_records(review_dir / "instances.parquet", InstanceAnnotation, where)
        if a.instance_class is InstanceClass.STENOSIS and a.review_status is not ReviewStatus.DELETED
    ]
    return EpisodeInputs(
        metadata,
        read_records(review_dir / "events.parquet", Event, where),
        read_records(hulls, Hull, where),
        read_records(ingest_dir / "frames.parquet", FrameRecord, where),
        stenosis,
    )
