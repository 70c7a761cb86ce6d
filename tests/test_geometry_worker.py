"""The closed loop's geometry worker: submission policy, completion, active interval, cancellation."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.pointmaps import view_point_maps
from pipeline.rules.point_map_pack import pack_point_maps
from tests.runtime_fixtures import INTRINSICS, frame, worker


def _offer(w, frames):
    for f in frames:
        w.offer(f, frame(f))


def test_submission_policy_idle_and_five_decisions_apart():
    w = worker(wait_decisions=1)
    w.begin_interval(0)
    _offer(w, range(0, 1))
    assert w.maybe_submit(1, 0) and w.requests == [(1, (0,))]
    assert not w.maybe_submit(1, 0), "busy: the request is pending"
    w.poll(2)  # due at k + 1: waited for
    assert w.idle and w.clip() is not None
    _offer(w, range(1, 60))
    for step in range(2, 6):
        assert not w.maybe_submit(step, 59), f"step {step}: fewer than 5 decisions since step 1"
    assert w.maybe_submit(6, 59)
    step, frames = w.requests[-1]
    assert step == 6 and frames == tuple(range(28, 60, 2)), "the interval's latest 16 views at stride two"
    w.close()


def test_clip_packs_the_completed_maps_of_the_interval():
    w = worker()
    w.begin_interval(3)
    _offer(w, range(3, 12))
    assert w.maybe_submit(1, 11)
    assert w.clip() is None, "nothing completed yet"
    w.poll(2)
    views = [3, 5, 7, 9, 11]
    expected = pack_point_maps([m.values for m in view_point_maps(w.estimator, [frame(f) for f in views], INTRINSICS)])
    clip = w.clip()
    assert clip.dtype == np.float32 and clip.shape == (4, 16, 112, 112)
    np.testing.assert_array_equal(clip, expected.astype(np.float32))
    assert len(w.seconds) == 1
    w.close()


def test_hardware_timing_uses_only_finished_work():
    gate = threading.Event()
    pool = ThreadPoolExecutor(max_workers=1)
    pool.submit(gate.wait)  # the worker's queue is blocked until the gate opens
    w = worker(wait_decisions=None, executor=pool)
    w.begin_interval(0)
    _offer(w, range(0, 5))
    assert w.maybe_submit(1, 4)
    w.poll(20)
    assert not w.idle and w.clip() is None, "not finished: still pending, nothing used"
    assert not w.maybe_submit(20, 4), "a new request only when idle"
    gate.set()
    w._pending.future.result(timeout=30)
    w.poll(21)
    assert w.idle and w.clip() is not None
    pool.shutdown()


def test_interval_end_and_close_cancel_pending_work():
    gate = threading.Event()
    pool = ThreadPoolExecutor(max_workers=1)
    pool.submit(gate.wait)
    w = worker(wait_decisions=1, executor=pool)
    w.begin_interval(0)
    _offer(w, range(0, 9))
    assert w.maybe_submit(1, 8)
    first = w._pending.future
    w.end_interval()  # reconstruction OFF
    assert first.cancelled() and w.idle and w.clip() is None
    _offer(w, range(9, 20))
    assert not w.maybe_submit(2, 19), "no active interval: no views, no requests"
    w.begin_interval(20)
    _offer(w, range(20, 23))
    assert w.maybe_submit(2, 22), "a new interval's first request goes at once"
    second = w._pending.future
    w.close()  # episode end
    assert second.cancelled() and w.clip() is None
    gate.set()
    pool.shutdown()


def test_simulated_time_decides_completion_not_the_thread():
    w = worker(wait_decisions=2)
    w.begin_interval(0)
    _offer(w, range(0, 3))
    assert w.maybe_submit(1, 2)
    w._pending.future.result(timeout=30)  # the thread is done ...
    w.poll(2)
    assert not w.idle and w.clip() is None, "... but a request made at step 1 completes at step 3"
    w.poll(3)
    assert w.idle and w.clip() is not None
    w.close()
