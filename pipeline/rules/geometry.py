"""Geometry availability (SPEC §3.11 and §4): which point maps a decision may use, if any.

One rule, used by the labels, the training loader, open-loop evaluation and the runtime.
Geometry is available at decision k when the executed reconstruction state before it,
s^r_{k-1}, is ON and a request of the current active interval has completed; the decision
then packs the maps of every completed request of the interval. Requests follow the
submission policy of SPEC §4:

- an active interval opens at the decision whose executed state switches OFF -> ON; its views
  are that decision's frame and every ``view_stride``-th frame after it;
- at a decision of the interval a request (its latest ``views`` views up to the decision's
  frame) goes out when none is pending and, after the interval's first request, at least
  ``min_decisions_between`` decisions have passed since the previous one;
- a request made at decision k is complete at decision k + ``wait_decisions``: the frame clock
  of the recorded decisions and of the simulator (the paper's DA3 job of 3.6 s always returns
  within one VLA decision of 25 s). On the lab robot a request completes when its thread does;
- switching ON -> OFF cancels a pending request and forgets the interval's maps.

:class:`GeometryClock` is this policy as a state machine over decisions (no images, no
threads); the runtime's :class:`~pipeline.runtime.geometry_worker.GeometryWorker` drives one,
and :func:`recorded_availability` runs one over a recorded episode's executed states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from pydantic import Field

from pipeline.config_base import Section
from schemas.vocab import ReconstructionState


class GeometryParams(Section):
    """The submission policy of the geometry requests (``labels.geometry``)."""

    view_stride: int = Field(2, ge=1, description="every n-th frame of the active interval is a view (the paper's 2)")
    views: int = Field(16, ge=1, le=16, description="views per request at most: the interval's latest")
    min_decisions_between: int = Field(5, ge=1, description="decisions from one request to the next, at least")
    wait_decisions: int = Field(
        1, ge=1, description="a request made at decision k is complete at k + this (recorded and simulated clock)"
    )


@dataclass(frozen=True)
class Request:
    step: int
    frames: tuple[int, ...]


@dataclass
class GeometryClock:
    """The submission policy's state: the active interval, its pending request and completed views.

    Per decision, in this order: :meth:`poll` (a pending request completes), read
    :attr:`available`, :meth:`switch` (the decision's new executed state), :meth:`maybe_submit`.
    """

    params: GeometryParams
    start_frame: int | None = None  # None: no active interval
    pending: Request | None = None
    completed: tuple[int, ...] = ()  # frames of the interval's completed views, in order
    last_submit: int | None = None
    requests: list[Request] = field(default_factory=list)  # every request made

    @property
    def active(self) -> bool:
        return self.start_frame is not None

    @property
    def available(self) -> tuple[int, ...]:
        """The frames whose maps a decision now uses; empty: geometry unavailable."""
        return self.completed if self.active else ()

    def poll(self, step: int, done: bool | None = None) -> Request | None:
        """Complete the pending request if it is due at decision ``step`` (``done``: the lab
        robot's thread state instead of the frame clock); the request completed, if any."""
        request = self.pending
        if request is None:
            return None
        due = done if done is not None else step >= request.step + self.params.wait_decisions
        if not due:
            return None
        self.pending = None
        self.completed = tuple(sorted(set(self.completed) | set(request.frames)))
        return request

    def switch(self, frame: int, state: ReconstructionState) -> bool:
        """The decision at ``frame`` set the executed state to ``state``; True when that opened
        or closed an interval (closing cancels the pending request)."""
        if state is ReconstructionState.ON and not self.active:
            self.start_frame, self.completed, self.last_submit, self.pending = frame, (), None, None
            return True
        if state is ReconstructionState.OFF and self.active:
            self.start_frame, self.completed, self.last_submit, self.pending = None, (), None, None
            return True
        return False

    def views(self, frame: int) -> tuple[int, ...]:
        """The interval's latest ``views`` view frames up to ``frame``."""
        if self.start_frame is None or frame < self.start_frame:
            return ()
        frames = range(self.start_frame, frame + 1, self.params.view_stride)
        return tuple(frames[-self.params.views :])

    def maybe_submit(self, step: int, frame: int) -> Request | None:
        """A request of the latest views at decision ``step`` (frame ``frame``) if the policy allows one."""
        if not self.active or self.pending is not None:
            return None
        if self.last_submit is not None and step - self.last_submit < self.params.min_decisions_between:
            return None
        request = Request(step, self.views(frame))
        self.pending, self.last_submit = request, step
        self.requests.append(request)
        return request


@dataclass(frozen=True)
class Availability:
    """The geometry of one stride decision: at it, and for the transition samples after it."""

    at_decision: tuple[int, ...]  # the frames of the maps the decision uses (empty: unavailable)
    after: tuple[int, ...]  # what a sample after it and before the next decision would use


def recorded_availability(
    steps: Sequence[int], frames: Sequence[int], states: Sequence[ReconstructionState], params: GeometryParams
) -> list[Availability]:
    """:class:`GeometryClock` over a recorded episode's stride decisions (their steps, frames and
    executed states s^r_k, in order), one :class:`Availability` each."""
    clock = GeometryClock(params)
    out = []
    for step, frame, state in zip(steps, frames, states, strict=True):
        clock.poll(step)
        at = clock.available
        clock.switch(frame, state)
        clock.maybe_submit(step, frame)
        out.append(Availability(at, clock.available))
    return out


def requested_frames(availability: Sequence[Availability]) -> tuple[int, ...]:
    """Every frame whose map some decision of the episode uses: the views to estimate."""
    return tuple(sorted({f for a in availability for f in (*a.at_decision, *a.after)}))
