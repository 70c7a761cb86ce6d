"""Run per-recording (per-episode) work in parallel, with results in input order.

One setting, ``executor.workers`` in params.yaml, decides the parallelism of every
per-episode stage. ``workers == 1`` runs in-process (simplest to debug and profile).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def map_episodes(fn: Callable[[T], R], items: Sequence[T] | Iterable[T], workers: int, desc: str) -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in order, over ``workers`` processes.

    ``fn`` must be a module-level function (it is pickled to the workers). A progress bar
    on stderr counts finished items.
    """
    items = list(items)
    bar = tqdm(total=len(items), desc=desc, unit="ep", leave=False)
    try:
        if workers <= 1 or len(items) <= 1:
            for item in items:
                yield fn(item)
                bar.update()
            return
        with ProcessPoolExecutor(max_workers=min(workers, len(items))) as pool:
            for result in pool.map(fn, items):
                yield result
                bar.update()
    finally:
        bar.close()
