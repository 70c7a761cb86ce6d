"""Training loader over the assembled dataset (data/endocausal): one sample per decision.

Frames and point maps are opened lazily with ``mmap_mode="r"`` in each worker; augmented
variants are rendered on the fly from the original frame with ``AugmentTransform``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from pipeline.core.augment import AugmentTransform
from pipeline.core.dataset_layout import DatasetLayout, pointmap_file
from pipeline.rules.geometry import GeometryParams
from pipeline.rules.point_map_pack import MAP_SHAPE, VIEWS, pack_point_maps
from schemas.augment import AugmentVariant
from schemas.dataset import FrameLocation
from schemas.pointmaps import PointMapIndex
from schemas.records import Episode
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ORIGINAL, Split
from training.frames import resize

_CLASS_TARGETS = (
    "navigation_state",
    "safety_constraint",
    "opening_shape",
    "motion_action",
    "reconstruction_action",
    "reconstruction_state_prev",
)
_FLAGS = tuple(f"{kind}_{lesion}" for kind in ("lesion_present", "write") for lesion in ("polyp", "ulcer", "stenosis"))


def _class_index(value: StrEnum) -> int:
    return list(type(value)).index(value)


class EndoCausalDataset(Dataset[dict[str, Any]]):
    """The decisions of one split, each with its image, history, instruction, geometry clip and targets.

    ``image`` is uint8 (3, H, W), ``history`` uint8 (history, 3, H, W): the episode's previous
    ``history`` stride-decision frames, oldest first, the earliest repeated at the start (the
    current frame when there is none). ``clip`` is float32 (4, 16, 112, 112): the maps of the
    decision's ``geometry_frames``, packed; zeros when geometry is unavailable. Class targets are
    indices into their ``schemas.vocab`` enum. With ``image_size`` (height, width) every rendered
    frame is resized to it once (the policy's input size).
    """

    def __init__(
        self, root: str | Path, split: Split | str, history: int, image_size: tuple[int, int] | None = None
    ) -> None:
        self.layout = DatasetLayout(Path(root))
        self.history = history
        self.image_size = image_size
        table = self.layout.table
        self.instruction: str = self.layout.read_info()["instruction"]
        built_with = json.loads(self.layout.params.read_text())  # meta/params.json: the dataset's sections
        self.geometry = GeometryParams.model_validate(built_with["labels"]["geometry"])
        self.decisions = read_records(table("decisions"), SplitDecision, where={"split": Split(split).value})
        self.episodes = {e.episode_id: e for e in read_records(table("episodes"), Episode)}
        variants = read_records(table("augment_variants"), AugmentVariant)
        self.transforms = {v.episode_id: AugmentTransform.from_record(v) for v in variants}
        self.written = {v.episode_id: v.frames_path for v in variants if v.frames_path}  # augment.write_frames
        self.frames = {
            (f.recording_id, f.frame_index): (f.file, f.row) for f in read_records(table("frames_index"), FrameLocation)
        }
        self.views: dict[tuple[str, int], PointMapIndex] = {
            (v.episode_id, v.frame_index): v for v in read_records(table("pointmap_index"), PointMapIndex)
        }
        steps: dict[str, list[int]] = {}
        for d in self.decisions:
            if not d.is_transition:
                steps.setdefault(d.episode_id, []).append(d.frame_index)
        self.steps = {episode: sorted(frames) for episode, frames in steps.items()}
        self._written_rows = {e: {f: row for row, f in enumerate(self.steps.get(e, []))} for e in self.written}
        self._arrays: dict[str, np.ndarray] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_arrays": {}}

    def __len__(self) -> int:
        return len(self.decisions)

    def _array(self, file: str) -> np.ndarray:
        if file not in self._arrays:
            self._arrays[file] = np.load(self.layout.path(file), mmap_mode="r")
        return self._arrays[file]

    def frame(self, decision: SplitDecision, frame_index: int) -> np.ndarray:
        """The uint8 (H, W, 3) frame of ``decision``'s episode. An augmented variant's stride frame is read
        from its pre-rendered file when the dataset has one (augment.write_frames), else rendered here
        from the original with the same ``AugmentTransform.image``."""
        written = self._written_rows.get(decision.episode_id, {}).get(frame_index)
        if written is not None:
            return np.array(self._array(self.written[decision.episode_id])[written])
        file, row = self.frames[decision.recording_id, frame_index]
        rgb = np.array(self._array(file)[row])
        transform = self.transforms.get(decision.episode_id)
        return transform.image(rgb) if transform is not None else rgb

    def history_frames(self, decision: SplitDecision) -> list[int]:
        """Frame indices of the ``history`` stride decisions before ``decision``, earliest repeated at the start."""
        previous = [f for f in self.steps.get(decision.episode_id, []) if f < decision.frame_index]
        previous = previous[-self.history :] if self.history else []
        pad = previous[0] if previous else decision.frame_index
        return [pad] * (self.history - len(previous)) + previous

    def view_map(self, view: PointMapIndex) -> np.ndarray:
        """One stored float16 (4, 112, 112) [X, Y, Z, M] view, from its episode's memory-mapped file."""
        return np.asarray(self._array(pointmap_file(view.file))[view.index_in_file])

    def clip(self, decision: SplitDecision) -> np.ndarray:
        """The packed point maps of ``decision``'s ``geometry_frames`` (the geometry rule, SPEC
        §3.11): float32 (4, 16, 112, 112); zeros when geometry is unavailable."""
        packed = self.packed(decision.episode_id, decision.geometry_frames)
        return np.zeros((MAP_SHAPE[0], VIEWS, *MAP_SHAPE[1:]), np.float32) if packed is None else packed

    def packed(self, episode_id: str, frames: Sequence[int]) -> np.ndarray | None:
        """float32 (4, 16, 112, 112): the episode's stored maps of those of ``frames`` it has, packed;
        None when it has none of them."""
        views = [self.views[episode_id, f] for f in frames if (episode_id, f) in self.views]
        return pack_point_maps([self.view_map(v) for v in views]).astype(np.float32) if views else None

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.samples([index])[0]

    def samples(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """The samples at ``indices``, rendering each frame and packing each clip they share once
        (a chunk of one episode: decisions between two geometry requests share their clip)."""
        rendered: dict[tuple[str, int], torch.Tensor] = {}
        packed: dict[tuple[str, tuple[int, ...]], torch.Tensor] = {}

        def frame(d: SplitDecision, index: int) -> torch.Tensor:
            if (d.episode_id, index) not in rendered:
                image = torch.from_numpy(self.frame(d, index)).permute(2, 0, 1)
                rendered[d.episode_id, index] = (
                    resize(image, self.image_size) if self.image_size else image.contiguous()
                )
            return rendered[d.episode_id, index]

        def clip(d: SplitDecision) -> torch.Tensor:
            key = (d.episode_id, tuple(d.geometry_frames))
            if key not in packed:
                packed[key] = torch.from_numpy(self.clip(d))
            return packed[key]

        return [self._sample(self.decisions[i], frame, clip) for i in indices]

    def episode_chunks(self, length: int, transitions: bool) -> list[list[list[int]]]:
        """Per episode (sorted by id), its decisions in frame order cut into consecutive chunks of ``length``.

        Stride decisions only, or with ``transitions`` the off-stride transition samples too.
        """
        order: dict[str, list[int]] = {}
        for i, d in enumerate(self.decisions):
            if transitions or not d.is_transition:
                order.setdefault(d.episode_id, []).append(i)
        chunks = []
        for episode in sorted(order):
            rows = sorted(order[episode], key=self._frame_order)
            chunks.append([rows[start : start + length] for start in range(0, len(rows), length)])
        return chunks

    def _frame_order(self, index: int) -> tuple[int, bool]:
        return self.decisions[index].frame_index, self.decisions[index].is_transition

    def _sample(
        self,
        d: SplitDecision,
        frame: Callable[[SplitDecision, int], torch.Tensor],
        clip: Callable[[SplitDecision], torch.Tensor],
    ) -> dict[str, Any]:
        episode = self.episodes[d.episode_id]
        image, history = frame(d, d.frame_index), self.history_frames(d)
        sample: dict[str, Any] = {
            "episode_id": d.episode_id,
            "frame_index": d.frame_index,
            "step": d.step,
            "variant": d.variant,
            "is_transition": d.is_transition,
            "needs_review": d.needs_review,
            "image": image,
            "history": torch.stack([frame(d, f) for f in history]) if history else image[None][:0],
            "instruction": self.instruction,
            "geometry_available": d.geometry_available,
            "clip": clip(d),
            "reasoning": d.reasoning,
            "report_polyp_present": episode.report_polyp_present,
            "report_ulcer_present": episode.report_ulcer_present,
            "report_stenosis_present": episode.report_stenosis_present,
            "report_opening_shape": _class_index(episode.opening_shape),
            "report_termination": _class_index(episode.termination),
        }
        sample.update((name, _class_index(getattr(d, name))) for name in _CLASS_TARGETS)
        sample.update((name, getattr(d, name)) for name in _FLAGS)
        return sample


def bench_loader(root: Path, split: Split, history: int, batch_size: int, batches: int, workers: int = 2) -> list[str]:
    """Samples/s through a DataLoader, and the dataset's bytes per episode scaled to 400 + 2,200 episodes."""
    dataset = EndoCausalDataset(root, split, history)
    loader = DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=workers, generator=torch.Generator().manual_seed(0)
    )
    start, seen = time.perf_counter(), 0
    for i, batch in enumerate(loader):
        seen += len(batch["image"])
        if i + 1 == batches:
            break
    rate = seen / (time.perf_counter() - start)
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
    return [
        f"loader: {seen} samples in {seen / rate:.2f} s: {rate:.1f} samples/s ({workers} workers, batch {batch_size})",
        f"size: {per_original / 2**20:.2f} MiB per original episode, "
        f"{per_augmented / 2**10:.1f} KiB per augmented episode; "
        f"full scale (400 recordings + 2,200 augmented) ~ {full / 2**30:.2f} GiB",
    ]
