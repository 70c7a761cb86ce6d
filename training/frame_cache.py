"""FrameCache: one split's frames, rendered and resized once, in one memory-mapped file.

Rendering a frame for the loader means reading the recording's stored frame, applying an
augmented variant's ``AugmentTransform.image`` at full resolution and resizing it to the
policy's input size (``training.frames.resize``): a few milliseconds, for every frame of
every sample, every epoch. The cache does exactly that once per (episode, frame) the split's
decisions show (their own frames and their history frames, which are stride decisions of the
split too) and stores the results, uint8 (n, 3, h, w), in one ``.npy``. Its name carries a
fingerprint of the dataset (tables, info, parameters, the frame files' sizes and times), the
split and the size, so a changed dataset never reads an old cache. It is written once
(temporary file, then one rename) and opened read-only with ``mmap_mode="r"``: DataLoader
workers share its pages, and a batch is a gather of rows.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from pipeline.core.dataset_layout import DatasetLayout
from schemas.atomic import atomic_path, sha256_file
from training.frames import resize

_FORMAT = 1  # bump when what a cache row holds changes
_BLOCK = 64  # frames rendered and written at a time while building


def fingerprint(
    layout: DatasetLayout, split: str, image_size: tuple[int, int] | None, keys: Sequence[tuple[str, int]]
) -> str:
    """16 hex digits identifying the cache's contents: the dataset's tables, info and parameters (by
    content), its frame files (by name, size and modification time), the split, the size and the keys."""
    digest = hashlib.sha256(f"{_FORMAT}\0{split}\0{image_size}\n".encode())
    digest.update("\n".join(f"{episode}\0{frame}" for episode, frame in keys).encode())
    for path in (layout.info, layout.params, *sorted(layout.tables_dir.glob("*.parquet"))):
        digest.update(f"{path.name}\0{sha256_file(path)}\n".encode())
    for path in sorted(layout.frames_dir.glob("*.npy")):
        stat = path.stat()
        digest.update(f"{path.name}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:16]


class FrameCache:
    """Rows of rendered frames, one per ``(episode_id, frame_index)`` key, in sorted key order."""

    def __init__(self, path: Path, keys: Sequence[tuple[str, int]]) -> None:
        self.path = path
        self.rows = {key: row for row, key in enumerate(keys)}
        self._array: np.ndarray | None = None

    @classmethod
    def open(
        cls,
        directory: Path,
        layout: DatasetLayout,
        split: str,
        image_size: tuple[int, int] | None,
        keys: Sequence[tuple[str, int]],
        render: Callable[[str, int], np.ndarray],
        workers: int = 2,
    ) -> FrameCache:
        """The cache of ``keys`` in ``directory``, built first if absent: ``render(episode_id, frame_index)``
        gives a key's uint8 (H, W, 3) frame, which is resized to ``image_size`` (None: kept); ``workers``
        DataLoader processes render blocks of frames (0: this process)."""
        keys = sorted(set(keys))
        size = "full" if image_size is None else f"{image_size[0]}x{image_size[1]}"
        path = Path(directory) / f"frames-{split}-{size}-{fingerprint(layout, split, image_size, keys)}.npy"
        cache = cls(path, keys)
        if not path.is_file():
            cache._build(render, image_size, workers)
            for old in path.parent.glob(f"frames-{split}-{size}-*.npy"):
                if old != path:
                    old.unlink(missing_ok=True)  # a cache of an earlier state of the dataset
        return cache

    def _build(
        self, render: Callable[[str, int], np.ndarray], image_size: tuple[int, int] | None, workers: int
    ) -> None:
        keys = list(self.rows)
        if not keys:
            raise ValueError(f"{self.path.name}: the split has no frames to cache")
        blocks = _Blocks([keys[i : i + _BLOCK] for i in range(0, len(keys), _BLOCK)], render, image_size)
        with atomic_path(self.path) as tmp:
            out: np.ndarray | None = None
            start = 0
            # its own generator: a loader draws its workers' base seed from the global RNG otherwise,
            # and a training run that builds the cache would then train unlike one that finds it
            loader = DataLoader(
                blocks, batch_size=None, num_workers=workers, collate_fn=_identity, generator=torch.Generator()
            )
            for frames in loader:
                if out is None:
                    shape = (len(keys), *frames.shape[1:])
                    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=shape)
                out[start : start + len(frames)] = frames.numpy()
                start += len(frames)
            assert out is not None and start == len(keys)
            out.flush()
            del out

    @property
    def array(self) -> np.ndarray:
        """The uint8 (n, 3, h, w) rows, memory-mapped read-only (opened once per process)."""
        if self._array is None:
            self._array = np.load(self.path, mmap_mode="r")
        return self._array

    def gather(self, rows: np.ndarray) -> torch.Tensor:
        """uint8 (*rows.shape, 3, h, w): the frames of ``rows`` (one numpy gather from the mapped file)."""
        return torch.from_numpy(self.array[rows])

    def __getstate__(self) -> dict[str, object]:
        return {**self.__dict__, "_array": None}  # each process maps the file itself


class _Blocks(Dataset[torch.Tensor]):
    """Blocks of keys -> uint8 (n, 3, h, w): each frame rendered, then resized alone (as the reference path)."""

    def __init__(
        self,
        blocks: Sequence[Sequence[tuple[str, int]]],
        render: Callable[[str, int], np.ndarray],
        image_size: tuple[int, int] | None,
    ) -> None:
        self.blocks, self.render, self.image_size = blocks, render, image_size

    def __len__(self) -> int:
        return len(self.blocks)

    def __getitem__(self, index: int) -> torch.Tensor:
        frames = [torch.from_numpy(self.render(*key)).permute(2, 0, 1) for key in self.blocks[index]]
        return torch.stack([resize(f, self.image_size) if self.image_size else f for f in frames])


def _identity(block: torch.Tensor) -> torch.Tensor:
    return block
