"""Run per-recording (per-episode) work in parallel, with results in input order.

One setting, ``executor`` in params.yaml (:class:`ExecutorParams`), decides how every
per-episode stage runs: in-process (``backend: local`` with ``workers: 1``, simplest to debug
and profile), on a local process pool, or as Ray tasks on a local instance or a cluster.
Whatever the backend, at most ``IN_FLIGHT_PER_WORKER * workers`` items are in flight, and each
result is yielded as soon as it and all before it are done, so memory stays bounded.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import closing, contextmanager
from itertools import islice
from types import ModuleType
from typing import Any, TypeVar

from tqdm import tqdm

from pipeline.config import ExecutorParams

T = TypeVar("T")
R = TypeVar("R")
H = TypeVar("H")

IN_FLIGHT_PER_WORKER = 2


def map_episodes(fn: Callable[[T], R], items: Iterable[T], executor: ExecutorParams, desc: str) -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in input order, run as ``executor`` says.

    ``fn`` must be picklable (a module-level function, or a partial of one). An exception
    raised by ``fn`` propagates as itself, whatever the backend; the items still in flight are
    cancelled. A progress bar on stderr counts finished items.
    """
    items = list(items)
    with (
        tqdm(total=len(items), desc=desc, unit="ep", leave=False) as bar,
        closing(_run(fn, items, executor)) as results,
    ):
        for result in results:
            yield result
            bar.update()


@contextmanager
def ray_session(executor: ExecutorParams) -> Iterator[None]:
    """Connect to Ray as ``executor`` says, unless already connected; disconnect only if this connected.

    ``ray_address: None`` starts a private local instance with ``workers`` CPUs. Wrap several
    stages in one session to pay Ray's start-up once.
    """
    ray = _ray()
    if ray.is_initialized():
        yield
        return
    options: dict[str, Any] = {"ignore_reinit_error": True, "include_dashboard": False, "log_to_driver": False}
    if executor.ray_address is None:
        ray.init(address="local", num_cpus=executor.workers, **options)
    else:
        ray.init(address=executor.ray_address, **options)
    try:
        yield
    finally:
        ray.shutdown()


def _run(fn: Callable[[T], R], items: list[T], executor: ExecutorParams) -> Iterator[R]:
    window = IN_FLIGHT_PER_WORKER * executor.workers
    if executor.backend == "ray":
        if items:
            yield from _ray_map(fn, items, executor, window)
    elif executor.workers <= 1 or len(items) <= 1:
        yield from map(fn, items)
    else:
        with ProcessPoolExecutor(max_workers=min(executor.workers, len(items))) as pool:
            yield from _in_order(lambda item: pool.submit(fn, item), Future.result, Future.cancel, items, window)


def _ray_map(fn: Callable[[T], R], items: list[T], executor: ExecutorParams, window: int) -> Iterator[R]:
    ray = _ray()
    with ray_session(executor):
        task = ray.remote(num_cpus=executor.ray_num_cpus_per_task)(_call)
        fn_ref = ray.put(fn)

        def collect(ref: Any) -> R:
            try:
                return ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                raise exc.cause from exc

        yield from _in_order(lambda item: task.remote(fn_ref, item), collect, ray.cancel, items, window)


def _in_order(
    submit: Callable[[T], H],
    collect: Callable[[H], R],
    cancel: Callable[[H], object],
    items: Iterable[T],
    window: int,
) -> Iterator[R]:
    """Keep ``window`` submitted items in flight; yield their results in submission order."""
    pending: deque[H] = deque()
    remaining = iter(items)
    try:
        pending.extend(submit(item) for item in islice(remaining, window))
        while pending:
            result = collect(pending.popleft())
            pending.extend(submit(item) for item in islice(remaining, 1))
            yield result
    finally:
        for handle in pending:
            cancel(handle)


def _call(fn: Callable[[T], R], item: T) -> R:
    """The Ray task: ``ray.remote`` takes only plain functions, ``fn`` may be a partial."""
    return fn(item)


def _ray() -> ModuleType:
    """Import Ray (slow, so only when asked for) with its usage reports to the network off."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    return ray
