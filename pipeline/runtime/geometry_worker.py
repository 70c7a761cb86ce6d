"""The asynchronous geometry worker of the closed loop (SPEC §4, Inference / robot trial).

When and what to request, and when a request counts as complete, is the one geometry rule
(:class:`pipeline.rules.geometry.GeometryClock`, ``labels.geometry``) that the labels, the
training loader and open-loop evaluation also follow; this worker adds the images and the
background thread. While the executed reconstruction state is ON (an *active interval*,
opened by :meth:`GeometryWorker.begin_interval`), the loop offers every camera frame; the
worker keeps the interval's views (every ``view_stride``-th frame, the latest ``views``). At
each decision the loop asks :meth:`~GeometryWorker.maybe_submit`; the estimator
(``pointmaps.backend``) runs a request in a background thread. :meth:`~GeometryWorker.poll`
collects a finished request of the active interval; the maps of all such requests, by frame,
are what :meth:`~GeometryWorker.clip` packs (:func:`pipeline.rules.point_map_pack.pack_point_maps`),
as the training loader packs a decision's ``geometry_frames``. Closing the interval (state OFF)
or the episode (:meth:`~GeometryWorker.close`) cancels pending work; its result is never used.

When a request counts as complete: on hardware, when its thread has finished
(``wait_decisions=None``). In simulation time is the frame count, not the wall clock, so a
request made at decision k is complete at decision k + ``labels.geometry.wait_decisions`` (the
loop waits for it there): the trials are deterministic.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pipeline.pointmaps import DepthEstimator, view_point_maps
from pipeline.rules.geometry import GeometryClock, GeometryParams
from pipeline.rules.point_map_pack import pack_point_maps
from schemas.records import Intrinsics
from schemas.vocab import ReconstructionState


@dataclass(frozen=True)
class _Pending:
    future: Future[_Result | None]
    cancel: threading.Event


@dataclass(frozen=True)
class _Result:
    maps: list[np.ndarray]  # (4, 112, 112) float16 per view, in frame order
    seconds: float  # the estimator's wall time for the request


class GeometryWorker:
    """Point maps of the active interval, estimated in the background (see the module doc)."""

    def __init__(
        self,
        estimator: DepthEstimator,
        intrinsics: Intrinsics,
        params: GeometryParams,
        hardware_timing: bool = False,
        executor: Executor | None = None,
    ):
        self.estimator, self.intrinsics, self.hardware_timing = estimator, intrinsics, hardware_timing
        self._clock = GeometryClock(params)
        self._executor = executor or ThreadPoolExecutor(max_workers=1, thread_name_prefix="geometry")
        self._own_executor = executor is None
        self._images: deque[tuple[int, np.ndarray]] = deque(maxlen=params.views)
        self._maps: dict[int, np.ndarray] = {}
        self._pending: _Pending | None = None
        self.seconds: list[float] = []  # estimator time of every request used

    @property
    def requests(self) -> list[tuple[int, tuple[int, ...]]]:
        """(step, frames) of every request made."""
        return [(r.step, r.frames) for r in self._clock.requests]

    @property
    def active(self) -> bool:
        return self._clock.active

    @property
    def idle(self) -> bool:
        return self._clock.pending is None

    def begin_interval(self, frame_index: int) -> None:
        """Reconstruction switched ON at this frame: a new active interval, empty."""
        self.end_interval()
        self._clock.switch(frame_index, ReconstructionState.ON)

    def end_interval(self) -> None:
        """Reconstruction switched OFF: cancel pending work and forget the interval's maps."""
        self._cancel_pending()
        self._clock.switch(0, ReconstructionState.OFF)
        self._images.clear()
        self._maps.clear()

    def offer(self, frame_index: int, image: np.ndarray) -> None:
        """A camera frame; kept when it is one of the interval's views."""
        if frame_index in self._clock.views(frame_index)[-1:]:
            if not self._images or self._images[-1][0] < frame_index:
                self._images.append((frame_index, image.copy()))

    def maybe_submit(self, step: int, frame_index: int) -> bool:
        """Request the latest views if the submission policy allows it at decision ``step``."""
        images = dict(self._images)
        if not images or not self.active or not self.idle:
            return False
        request = self._clock.maybe_submit(step, frame_index)
        if request is None:
            return False
        cancel = threading.Event()
        future = self._executor.submit(self._estimate, [images[f] for f in request.frames], cancel)
        self._pending = _Pending(future, cancel)
        return True

    def poll(self, step: int) -> None:
        """Take in the pending request if it is complete at decision ``step`` (see the module
        doc); an estimator error is raised here, in the loop's thread."""
        if self._pending is None:
            return
        future = self._pending.future
        request = self._clock.poll(step, future.done() if self.hardware_timing else None)
        if request is None:
            return  # simulated time: not complete yet, however fast the thread was
        self._pending = None
        result = future.result()  # never None: a cancelled request is no longer pending
        self._maps.update(zip(request.frames, result.maps))
        self.seconds.append(result.seconds)

    @property
    def available(self) -> tuple[int, ...]:
        """The frames of the completed maps a decision now uses (the geometry rule); empty: none."""
        return self._clock.available

    def clip(self) -> np.ndarray | None:
        """float32 (4, 16, 112, 112): the completed maps of the active interval, packed; None without any."""
        if not self.available:
            return None
        return pack_point_maps([self._maps[f] for f in self.available]).astype(np.float32)

    def close(self) -> None:
        """Episode end: cancel pending work; the worker's own thread is released."""
        self.end_interval()
        if self._own_executor:
            self._executor.shutdown(wait=False, cancel_futures=True)

    def _cancel_pending(self) -> None:
        if self._pending is not None:
            self._pending.cancel.set()
            self._pending.future.cancel()
            self._pending = None

    def _estimate(self, images: list[np.ndarray], cancel: threading.Event) -> _Result | None:
        """The request's maps, batch by batch; None as soon as it is cancelled."""
        start = time.perf_counter()
        maps: list[np.ndarray] = []
        batch = self.estimator.batch_frames
        for first in range(0, len(images), batch):
            if cancel.is_set():
                return None
            maps += [m.values for m in view_point_maps(self.estimator, images[first : first + batch], self.intrinsics)]
        return _Result(maps, time.perf_counter() - start)
