"""``endocausal bench loader``: the training loader's samples/s, the frame cache against the reference path.

Both paths load the same batches through the same DataLoader: training's batches (the next
``train.chunk_length`` consecutive stride decisions of each of the recipe's
``episodes_per_step`` of its ``open_episodes`` episodes under way, drawn at random, original
and augmented episodes mixed as the split has them), at the policy's image size and history.
The reference path renders and resizes every frame per sample
(``EndoCausalDataset.rendered_samples``); the fast path gathers rows of the split's
``FrameCache``, whose one-off build time is printed beside. Each rate is timed from the first
batch on (the workers' start-up excluded); peak memory is each process's high-water RSS
(``VmHWM``; the memory-mapped cache's pages count in it, shared between the processes).
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, Dataset

from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ORIGINAL, Split
from training.chunks import interleaved_steps
from training.dataset import EndoCausalDataset


class _Batches(Dataset[list[dict[str, Any]]]):
    def __init__(self, dataset: EndoCausalDataset, batches: Sequence[list[int]], reference: bool) -> None:
        self.dataset, self.batches, self.reference = dataset, batches, reference

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, index: int) -> list[dict[str, Any]]:
        rows = self.batches[index]
        return self.dataset.rendered_samples(rows) if self.reference else self.dataset.samples(rows)


def _identity(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return batch


def training_batches(
    dataset: EndoCausalDataset, chunk_length: int, open_episodes: int, episodes: int, count: int, seed: int = 0
) -> list[list[int]]:
    """``count`` training batches: each step's chunks of ``episodes`` of ``open_episodes`` under way,
    as training draws them (``training.chunks.interleaved_steps``), as many epochs as it takes."""
    chunks = dataset.episode_chunks(chunk_length, transitions=False)
    epochs = -(-count * episodes // sum(map(len, chunks))) + 1
    steps = interleaved_steps(chunks, epochs, open_episodes, episodes, torch.Generator().manual_seed(seed))
    return [[i for _, _, rows, _ in step for i in rows] for step in steps[:count]]


def _peak_rss(pid: int | str = "self") -> int:
    """Bytes: the process's high-water resident set size (0 where /proc is not readable)."""
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak_rss() -> None:
    """Start the driver's high-water mark afresh (Linux: clear_refs 5); a no-op where not allowed."""
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def _timed(loader: DataLoader, batches: int) -> tuple[float, int, list[int]]:
    """Samples/s from the first batch on, samples timed, and each worker's peak RSS."""
    iterator: Iterator[list[dict[str, Any]]] = iter(loader)
    next(iterator)  # the workers' start-up and first batch
    start, seen = time.perf_counter(), 0
    for _ in range(batches - 1):
        seen += len(next(iterator))
    rate = seen / (time.perf_counter() - start)
    workers = [_peak_rss(w.pid) for w in getattr(iterator, "_workers", [])]
    del iterator
    return rate, seen, workers


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB"


def bench_loader(
    root: Path,
    split: Split,
    history: int,
    image_size: tuple[int, int],
    chunk_length: int,
    open_episodes: int,
    episodes: int,
    batches: int,
    reference_batches: int,
    workers: int = 2,
    cache_dir: Path | None = None,
) -> list[str]:
    """The loader's lines: the dataset's size, both paths' samples/s and their ratio, the cache's build
    time and size, peak memory, and the dataset's bytes per episode scaled to 400 + 2,200 episodes.
    ``cache_dir`` None: a temporary directory (the cache is built in the run and removed)."""
    with tempfile.TemporaryDirectory(prefix="endocausal-frame-cache-") as tmp:
        directory = Path(cache_dir) if cache_dir is not None else Path(tmp)
        reference = EndoCausalDataset(root, split, history, image_size)
        order = training_batches(reference, chunk_length, open_episodes, episodes, max(batches, reference_batches))
        stride = sum(not d.is_transition for d in reference.decisions)
        augmented = sum(reference.decisions[i].variant != ORIGINAL for rows in order[:batches] for i in rows)
        variants = {d.episode_id: d.variant for d in reference.decisions}
        lines = [
            f"loader: {split.value} split of {root}: {len(reference)} decisions ({stride} stride) in "
            f"{len(variants)} episodes ({sum(v == ORIGINAL for v in variants.values())} original); batch = the next "
            f"{chunk_length} stride decisions of {episodes} of {open_episodes} episodes under way, history {history}, "
            f"{image_size[0]}x{image_size[1]}, "
            f"{workers} workers; timed batches {augmented / max(1, sum(map(len, order[:batches]))):.0%} augmented"
        ]

        def loader(dataset: EndoCausalDataset, count: int, old: bool) -> DataLoader:
            return DataLoader(
                _Batches(dataset, order[:count], old), batch_size=None, num_workers=workers, collate_fn=_identity
            )

        _reset_peak_rss()
        old_rate, old_seen, old_workers = _timed(loader(reference, reference_batches, True), reference_batches)
        old_driver = _peak_rss()
        _reset_peak_rss()
        start = time.perf_counter()
        fast = EndoCausalDataset(root, split, history, image_size, frame_cache=directory)
        built = time.perf_counter() - start
        assert fast.cache is not None
        rate, seen, fast_workers = _timed(loader(fast, batches, False), batches)
        driver = _peak_rss()
        lines += [
            f"loader reference path (render + resize per sample): {old_seen} samples, {old_rate:.1f} samples/s; "
            f"peak RSS driver {_mib(old_driver)}, workers {', '.join(map(_mib, old_workers)) or '-'}",
            f"loader frame cache: {seen} samples, {rate:.1f} samples/s (x{rate / old_rate:.1f} the reference path); "
            f"peak RSS driver {_mib(driver)}, workers {', '.join(map(_mib, fast_workers)) or '-'}",
            f"frame cache: {len(fast.cache.rows)} frames, {_mib(fast.cache.path.stat().st_size)}, "
            f"opened or built in {built:.1f} s ({fast.cache.path.name})",
            _dataset_size(reference),
        ]
    return lines


def _dataset_size(dataset: EndoCausalDataset) -> str:
    layout = dataset.layout
    info = layout.read_info()
    episodes = info["counts"]["episodes"]
    decisions = sum(info["counts"]["decisions"].values())
    augmented_rows = sum(d.variant != ORIGINAL for d in read_records(layout.table("decisions"), SplitDecision))
    size = {
        name: sum(p.stat().st_size for p in directory.rglob("*") if p.is_file())
        for name, directory in (
            ("tables", layout.tables_dir),
            ("frames", layout.frames_dir),
            ("pointmaps", layout.pointmaps_dir),
        )
    }
    per_augmented = size["tables"] * augmented_rows / decisions / max(episodes["augmented"], 1)
    per_original = (
        size["frames"] + size["pointmaps"] + size["tables"] * (decisions - augmented_rows) / decisions
    ) / episodes["original"]
    full = 400 * per_original + 2200 * per_augmented
    return (
        f"size: {per_original / 2**20:.2f} MiB per original episode, "
        f"{per_augmented / 2**10:.1f} KiB per augmented episode; "
        f"full scale (400 recordings + 2,200 augmented) ~ {full / 2**30:.2f} GiB"
    )
