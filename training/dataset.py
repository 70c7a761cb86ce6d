"""Training loader over the assembled dataset (data/endocausal): one sample per decision.

Frames and point maps are opened lazily with ``mmap_mode="r"`` in each worker. Without a
frame cache (the reference path) augmented variants are rendered on the fly from the
original frame with ``AugmentTransform`` and resized per sample; with one
(``frame_cache=``, ``training.frame_cache.FrameCache``) every frame the split shows is
rendered and resized once into one memory-mapped file and a batch gathers its rows: the same
pixels. Either way a packed point-map clip is packed once per call and, with the cache, kept
for the next calls of the process (a few, least recently used first out).
"""

from __future__ import annotations

import functools
import json
from collections import OrderedDict
from collections.abc import Sequence
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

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
from schemas.vocab import Split
from training.frame_cache import FrameCache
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


_CLIPS_KEPT = 16  # clips a process keeps between calls (at most 3.2 MB each: the zeros are one tensor)


@functools.cache
def _positions(kind: type[StrEnum]) -> dict[StrEnum, int]:
    return {value: i for i, value in enumerate(kind)}


def _class_index(value: StrEnum) -> int:
    return _positions(type(value))[value]


class EndoCausalDataset(Dataset[dict[str, Any]]):
    """The decisions of one split, each with its image, history, instruction, geometry clip and targets.

    ``image`` is uint8 (3, H, W), ``history`` uint8 (history, 3, H, W): the episode's previous
    ``history`` stride-decision frames, oldest first, the earliest repeated at the start (the
    current frame when there is none). ``clip`` is float32 (4, 16, 112, 112): the maps of the
    decision's ``geometry_frames``, packed; zeros when geometry is unavailable. Class targets are
    indices into their ``schemas.vocab`` enum. With ``image_size`` (height, width) every rendered
    frame is resized to it once (the policy's input size).

    With ``frame_cache`` (a directory) the split's rendered, resized frames are read from a
    ``FrameCache`` there, built on first use: the samples are equal to the reference path's
    (no cache), and their tensors may share storage with each other and with the process's
    kept clips, so treat them as read-only.
    """

    def __init__(
        self,
        root: str | Path,
        split: Split | str,
        history: int,
        image_size: tuple[int, int] | None = None,
        frame_cache: str | Path | None = None,
    ) -> None:
        self.layout = DatasetLayout(Path(root))
        self.split = Split(split)
        self.history = history
        self.image_size = tuple(image_size) if image_size is not None else None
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
        self._clips: OrderedDict[tuple[str, tuple[int, ...]], torch.Tensor] = OrderedDict()
        self._zeros: torch.Tensor | None = None
        self.cache: FrameCache | None = None
        self._recording = {d.episode_id: d.recording_id for d in self.decisions}
        if frame_cache is not None:
            keys = {(d.episode_id, f) for d in self.decisions for f in (d.frame_index, *self.history_frames(d))}
            self.cache = FrameCache.open(
                Path(frame_cache), self.layout, self.split.value, self.image_size, sorted(keys), self._render_key
            )

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_arrays": {}, "_clips": OrderedDict(), "_zeros": None}

    def __len__(self) -> int:
        return len(self.decisions)

    def _array(self, file: str) -> np.ndarray:
        if file not in self._arrays:
            self._arrays[file] = np.load(self.layout.path(file), mmap_mode="r")
        return self._arrays[file]

    def frame(self, decision: SplitDecision, frame_index: int) -> np.ndarray:
        """The uint8 (H, W, 3) frame of ``decision``'s episode (full size: :meth:`render`)."""
        return self.render(decision.episode_id, decision.recording_id, frame_index)

    def _render_key(self, episode_id: str, frame_index: int) -> np.ndarray:
        return self.render(episode_id, self._recording[episode_id], frame_index)

    def render(self, episode_id: str, recording_id: str, frame_index: int) -> np.ndarray:
        """The uint8 (H, W, 3) frame of an episode. An augmented variant's stride frame is read
        from its pre-rendered file when the dataset has one (augment.write_frames), else rendered here
        from the original with the same ``AugmentTransform.image``."""
        written = self._written_rows.get(episode_id, {}).get(frame_index)
        if written is not None:
            return np.array(self._array(self.written[episode_id])[written])
        file, row = self.frames[recording_id, frame_index]
        rgb = np.array(self._array(file)[row])
        transform = self.transforms.get(episode_id)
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
        """The samples at ``indices``, rendering (or, with the frame cache, gathering) each frame and
        packing each clip they share once (a chunk of one episode: decisions between two geometry
        requests share their clip)."""
        if self.cache is None:
            return self.rendered_samples(indices)
        decisions = [self.decisions[i] for i in indices]
        rows = np.array(
            [[self.cache.rows[d.episode_id, f] for f in (*self.history_frames(d), d.frame_index)] for d in decisions],
            dtype=np.int64,
        ).reshape(len(decisions), self.history + 1)
        frames = self.cache.gather(rows)  # (B, history + 1, 3, h, w): history, then the current frame
        return [
            self._sample(d, frames[i, -1], frames[i, : self.history], self._kept_clip(d))
            for i, d in enumerate(decisions)
        ]

    def _kept_clip(self, d: SplitDecision) -> torch.Tensor:
        """:meth:`clip` as a tensor, kept for later calls (the zeros of every clip without maps: one tensor)."""
        key = (d.episode_id, tuple(d.geometry_frames))
        if key in self._clips:
            self._clips.move_to_end(key)
            return self._clips[key]
        packed = self.packed(*key)
        if packed is None:
            if self._zeros is None:
                self._zeros = torch.zeros((MAP_SHAPE[0], VIEWS, *MAP_SHAPE[1:]))
            self._clips[key] = self._zeros
        else:
            self._clips[key] = torch.from_numpy(packed)
        while len(self._clips) > _CLIPS_KEPT:
            self._clips.popitem(last=False)
        return self._clips[key]

    def rendered_samples(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """:meth:`samples` by the reference path: every frame rendered from the stored frames and
        resized here, every clip packed here (what the frame cache must equal)."""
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

        def sample(d: SplitDecision) -> dict[str, Any]:
            image, history = frame(d, d.frame_index), self.history_frames(d)
            stacked = torch.stack([frame(d, f) for f in history]) if history else image[None][:0]
            return self._sample(d, image, stacked, clip(d))

        return [sample(self.decisions[i]) for i in indices]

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
        self, d: SplitDecision, image: torch.Tensor, history: torch.Tensor, clip: torch.Tensor
    ) -> dict[str, Any]:
        episode = self.episodes[d.episode_id]
        sample: dict[str, Any] = {
            "episode_id": d.episode_id,
            "frame_index": d.frame_index,
            "step": d.step,
            "variant": d.variant,
            "is_transition": d.is_transition,
            "needs_review": d.needs_review,
            "image": image,
            "history": history,
            "instruction": self.instruction,
            "geometry_available": d.geometry_available,
            "clip": clip,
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
