"""Episode timelines (SPEC §3.5) and navigation states (SPEC §3.6).

A valid timeline has, in this order (equal frames allowed), exactly one usable-view
boundary, stenosis confirmation, reconstruction start, stenosis entry, at most one
distal-end confirmation, reconstruction stop and termination; recovery intervals lie
between the usable-view boundary and termination and do not overlap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from schemas.errors import EndoCausalError
from schemas.records import Event
from schemas.vocab import EventType, NavigationState, RecoveryKind, Termination

ORDER = (
    EventType.USABLE_VIEW,
    EventType.STENOSIS_CONFIRMATION,
    EventType.RECONSTRUCTION_START,
    EventType.STENOSIS_ENTRY,
    EventType.DISTAL_END_CONFIRMATION,
    EventType.RECONSTRUCTION_STOP,
    EventType.TERMINATION,
)
OPTIONAL = frozenset({EventType.DISTAL_END_CONFIRMATION})


class TimelineError(EndoCausalError, ValueError):
    """An episode's events break SPEC §3.5; the message names the episode and the events."""


@dataclass(frozen=True)
class Recovery:
    start: int
    end: int  # inclusive
    kind: RecoveryKind


@dataclass(frozen=True)
class Timeline:
    episode_id: str
    usable_view: int
    stenosis_confirmation: int
    reconstruction_start: int
    stenosis_entry: int
    distal_end_confirmation: int | None
    reconstruction_stop: int
    termination: int
    outcome: Termination
    recoveries: tuple[Recovery, ...]

    @property
    def traverse_end(self) -> int:
        """Where traversal ends: distal-end confirmation, or reconstruction stop without one."""
        return self.distal_end_confirmation if self.distal_end_confirmation is not None else self.reconstruction_stop


def _describe(e: Event) -> str:
    return f"{e.event_type.value}@{e.frame_index}" + (f"-{e.end_frame_index}" if e.end_frame_index is not None else "")


def episode_timeline(episode_id: str, events: Sequence[Event]) -> Timeline:
    """The validated timeline of one episode's events."""
    problems: list[str] = []
    found: dict[EventType, Event] = {}
    for e in sorted(events, key=lambda e: (e.frame_index, ORDER.index(e.event_type) if e.event_type in ORDER else 99)):
        if e.event_type is EventType.RECOVERY:
            continue
        if e.event_type in found:
            problems.append(f"duplicated {e.event_type.value}: {_describe(found[e.event_type])} and {_describe(e)}")
        else:
            found[e.event_type] = e
    missing = [t.value for t in ORDER if t not in found and t not in OPTIONAL]
    if missing:
        problems.append(f"missing required event(s): {', '.join(missing)}")
    present = [found[t] for t in ORDER if t in found]
    for before, after in zip(present, present[1:]):
        if after.frame_index < before.frame_index:
            problems.append(f"out of order: {_describe(after)} comes before {_describe(before)}")
    if problems:
        raise TimelineError(f"episode {episode_id}: " + "; ".join(problems))
    frame = {t: e.frame_index for t, e in found.items()}
    recoveries = sorted((e for e in events if e.event_type is EventType.RECOVERY), key=lambda e: e.frame_index)
    for e in recoveries:
        if e.frame_index < frame[EventType.USABLE_VIEW] or e.end_frame_index > frame[EventType.TERMINATION]:
            problems.append(
                f"recovery {_describe(e)} lies outside usable_view@{frame[EventType.USABLE_VIEW]}.."
                f"termination@{frame[EventType.TERMINATION]}"
            )
    for a, b in zip(recoveries, recoveries[1:]):
        if b.frame_index <= a.end_frame_index:
            problems.append(f"recovery intervals overlap: {_describe(a)} and {_describe(b)}")
    if problems:
        raise TimelineError(f"episode {episode_id}: " + "; ".join(problems))
    return Timeline(
        episode_id=episode_id,
        usable_view=frame[EventType.USABLE_VIEW],
        stenosis_confirmation=frame[EventType.STENOSIS_CONFIRMATION],
        reconstruction_start=frame[EventType.RECONSTRUCTION_START],
        stenosis_entry=frame[EventType.STENOSIS_ENTRY],
        distal_end_confirmation=frame.get(EventType.DISTAL_END_CONFIRMATION),
        reconstruction_stop=frame[EventType.RECONSTRUCTION_STOP],
        termination=frame[EventType.TERMINATION],
        outcome=found[EventType.TERMINATION].termination,
        recoveries=tuple(Recovery(e.frame_index, e.end_frame_index, e.recovery_kind) for e in recoveries),
    )


def navigation_state(timeline: Timeline, frame: int) -> NavigationState | None:
    """n_k at a frame; None before the usable-view boundary (no decision there)."""
    if frame < timeline.usable_view:
        return None
    if frame >= timeline.termination:
        return NavigationState.COMPLETED if timeline.outcome is Termination.COMPLETE else NavigationState.TERMINATED
    if frame < timeline.stenosis_confirmation:
        return NavigationState.EXPLORE_LUMEN
    if frame < timeline.reconstruction_start:
        return NavigationState.ALIGN_STENOSIS
    if frame < timeline.stenosis_entry:
        return NavigationState.PREPARE_STENOSIS_ENTRY
    if frame < timeline.traverse_end:
        return NavigationState.TRAVERSE_STENOSIS
    return NavigationState.CONFIRM_STENOSIS_END


def recovery_at(timeline: Timeline, frame: int) -> RecoveryKind | None:
    """The kind of the recovery interval covering a frame, if any."""
    for r in timeline.recoveries:
        if r.start <= frame <= r.end:
            return r.kind
    return None
