"""SAM 3 proposer: text-prompted video detection and tracking from a local checkpoint.

The recording is consumed in chunks of ``propose.sam3.chunk_frames`` frames; each chunk is
its own ``Sam3VideoModel`` session, so memory is bounded by the chunk, not the recording.
Within a session every frame is emitted, in order: the session's hotstart buffer is
flushed when propagation reaches the chunk's last frame.

SAM 3 numbers its objects per session, so ``TrackLinker`` maps them to per-recording
track ids. At a chunk boundary the objects on the chunk's first frame continue the tracks
of the same class on the previous frame (the last frame of the previous chunk) whose masks
overlap them with IoU >= ``LINK_IOU``, one to one, highest IoU first; every other object
starts a new track. A track therefore breaks at a boundary only if the object is absent on
either boundary frame or moved too much between them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np
import torch
from transformers import AutoConfig, Sam3VideoModel, Sam3VideoProcessor

from annotator.masks import mask_iou
from pipeline.config import Sam3Params
from pipeline.proposers.base import MaskProposal
from schemas.atomic import sha256_tree
from schemas.errors import EndoCausalError
from schemas.vocab import InstanceClass, ProposerBackend

LINK_IOU = 0.5  # least mask IoU across a chunk boundary for an object to keep its track id


class Sam3CheckpointError(EndoCausalError, ValueError):
    """The SAM 3 checkpoint directory is missing or cannot be loaded."""


@dataclass(frozen=True)
class FrameObject:
    """One SAM 3 object on one frame, after post-processing."""

    object_id: int  # SAM 3's id, unique within a session
    instance_class: InstanceClass
    mask: np.ndarray  # bool (H, W)
    score: float


class TrackLinker:
    """Stable per-recording track ids for SAM 3's per-session object ids (see the module doc)."""

    def __init__(self, min_iou: float = LINK_IOU) -> None:
        self._min_iou = min_iou
        self._next_id = 0
        self._session: dict[int, int] = {}  # object id -> track id, this session
        self._last: list[tuple[int, FrameObject]] = []  # (track id, object) on the last frame
        self._boundary: list[tuple[int, FrameObject]] = []  # candidates for the next frame

    def new_session(self) -> None:
        """The next frame starts a new session: its objects may continue the last frame's tracks."""
        self._session = {}
        self._boundary = self._last

    def assign(self, objects: Sequence[FrameObject]) -> list[int]:
        """Track ids of one frame's objects, in their order; frames must come in order."""
        fresh = [o for o in objects if o.object_id not in self._session]
        pairs = sorted(
            (
                (mask_iou(o.mask, prev.mask), o.object_id, track)
                for o in fresh
                for track, prev in self._boundary
                if o.instance_class is prev.instance_class
            ),
            key=lambda pair: (-pair[0], pair[1], pair[2]),
        )
        taken: set[int] = set()
        for iou, object_id, track in pairs:
            if iou >= self._min_iou and object_id not in self._session and track not in taken:
                self._session[object_id] = track
                taken.add(track)
        for o in fresh:
            if o.object_id not in self._session:
                self._session[o.object_id] = self._next_id
                self._next_id += 1
        self._boundary = []
        tracks = [self._session[o.object_id] for o in objects]
        self._last = list(zip(tracks, objects))
        return tracks


def resolve_device(device: str) -> torch.device:
    """``auto`` is the first CUDA device when there is one, else the CPU."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"propose.sam3.device is {device!r} but CUDA is not available")
    return torch.device(device)


def load_sam3(checkpoint: Path, device: torch.device) -> tuple[Sam3VideoModel, Sam3VideoProcessor]:
    """Model (eval mode, on ``device``) and processor from a local checkpoint directory only."""
    where = f"{checkpoint} (params key propose.sam3.checkpoint)"
    if not checkpoint.is_dir():
        raise Sam3CheckpointError(f"SAM 3 checkpoint directory not found: {where}")
    try:
        kind = AutoConfig.from_pretrained(checkpoint, local_files_only=True).model_type
        if kind != "sam3_video":  # another model type would load with random SAM 3 weights
            raise ValueError(f"its config is a {kind!r} model, not 'sam3_video'")
        model = Sam3VideoModel.from_pretrained(checkpoint, local_files_only=True, dtype=torch.float32)
        processor = Sam3VideoProcessor.from_pretrained(checkpoint, local_files_only=True)
    except (OSError, ValueError, KeyError) as exc:
        raise Sam3CheckpointError(f"cannot load a SAM 3 video checkpoint from {where}: {exc}") from exc
    return model.to(device).eval(), processor


class Sam3Proposer:
    """The Proposer of ``propose.backend: sam3``: one text prompt per instance class."""

    backend = ProposerBackend.SAM3

    def __init__(
        self,
        model: Sam3VideoModel,
        processor: Sam3VideoProcessor,
        params: Sam3Params,
        prompts: Sequence[InstanceClass],
        checkpoint_sha256: str,
    ) -> None:
        self.model = model
        self.processor = processor
        self.params = params
        self.prompts = tuple(dict.fromkeys(prompts))
        self.model_id = params.model_id
        self.checkpoint_sha256 = checkpoint_sha256
        # The processor binarises mask logits at 0; shifting them by logit(mask_threshold)
        # makes that cut at the configured probability.
        self._mask_logit = float(torch.logit(torch.tensor(params.mask_threshold, dtype=torch.float64), eps=1e-6))

    @classmethod
    def from_checkpoint(cls, params: Sam3Params, prompts: Sequence[InstanceClass]) -> Sam3Proposer:
        """Load ``params.checkpoint`` on ``params.device``; its sha256 is the proposals' provenance."""
        checkpoint = Path(params.checkpoint)
        model, processor = load_sam3(checkpoint, resolve_device(params.device))
        return cls(model, processor, params, prompts, sha256_tree(checkpoint))

    def propose(self, frames: Iterable[np.ndarray], n_frames: int) -> Iterator[MaskProposal]:
        """Proposals for the first ``n_frames`` frames, streamed chunk by chunk in frame order."""
        linker = TrackLinker()
        remaining = islice(frames, n_frames)
        start = 0
        while chunk := list(islice(remaining, self.params.chunk_frames)):
            linker.new_session()
            for offset, objects in self._propagate(chunk):
                for track, o in zip(linker.assign(objects), objects):
                    yield MaskProposal(
                        frame_index=start + offset,
                        track_id=track,
                        instance_class=o.instance_class,
                        mask=o.mask,
                        score=o.score,
                        prompt=o.instance_class.value,
                    )
            start += len(chunk)

    @torch.inference_mode()
    def _propagate(self, chunk: list[np.ndarray]) -> Iterator[tuple[int, list[FrameObject]]]:
        """(frame offset, non-empty objects scoring at least score_threshold) for every frame of
        one session; all prompts share each frame's vision features."""
        session = self.processor.init_video_session(video=chunk, inference_device=self.model.device)
        self.processor.add_text_prompt(session, [p.value for p in self.prompts])
        for out in self.model.propagate_in_video_iterator(inference_session=session):
            out.obj_id_to_mask = {i: m - self._mask_logit for i, m in out.obj_id_to_mask.items()}
            result = self.processor.postprocess_outputs(session, out)
            classes = {i: InstanceClass(text) for text, ids in result["prompt_to_obj_ids"].items() for i in ids}
            objects = [
                FrameObject(i, classes[i], mask, score)
                for i, score, mask in zip(
                    result["object_ids"].tolist(), result["scores"].tolist(), result["masks"].cpu().numpy()
                )
                if score >= self.params.score_threshold and mask.any()
            ]
            yield out.frame_idx, objects
