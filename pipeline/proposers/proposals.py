"""Proposal records of one recording: the configured proposer run over its video, masks as COCO RLE.

Each proposal keeps the provenance of the model that made it (backend, model id,
checkpoint sha256, prompt, params hash).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from annotator.masks import encode_coco_rle, mask_bbox
from pipeline.config import ProposeParams, params_hash
from pipeline.core.video import iter_video_frames
from pipeline.proposers.base import MaskProposal, Proposer
from schemas.records import Proposal, RecordingMetadata
from schemas.vocab import ProposerBackend


def make_proposer(params: ProposeParams) -> Proposer:
    """The configured backend; model code is imported only when it is used."""
    if params.backend is ProposerBackend.SAM3:
        from pipeline.proposers.sam3 import Sam3Proposer

        return Sam3Proposer.from_checkpoint(params.sam3, params.prompts)
    from pipeline.proposers.classical import ClassicalProposer

    return ClassicalProposer(params.classical, params.prompts)


def proposal_id(recording_id: str, backend: ProposerBackend, track_id: int, frame_index: int) -> str:
    return f"{recording_id}/{backend.value}/t{track_id}/f{frame_index}"


def proposal_record(
    recording_id: str,
    p: MaskProposal,
    backend: ProposerBackend,
    model_id: str,
    params_hash: str,
    checkpoint_sha256: str | None = None,
) -> Proposal:
    """The stored form of one proposed mask: COCO RLE plus the provenance of its model."""
    rle = encode_coco_rle(p.mask)
    return Proposal(
        proposal_id=proposal_id(recording_id, backend, p.track_id, p.frame_index),
        recording_id=recording_id,
        frame_index=p.frame_index,
        track_id=p.track_id,
        instance_class=p.instance_class,
        mask_rle=rle.counts,
        mask_height=rle.height,
        mask_width=rle.width,
        bbox=mask_bbox(p.mask),
        area=int(p.mask.sum()),
        score=float(p.score),
        backend=backend,
        model_id=model_id,
        checkpoint_sha256=checkpoint_sha256,
        prompt=p.prompt,
        params_hash=params_hash,
    )


def recording_proposals(
    proposer: Proposer, metadata: RecordingMetadata, video: Path, params: ProposeParams
) -> Iterator[Proposal]:
    """Run ``proposer`` over one recording's video, streaming frames, and encode its masks."""
    digest = params_hash(params)
    for p in proposer.propose(iter_video_frames(video), metadata.frame_count):
        if int(p.mask.sum()) >= params.min_area_px:
            yield proposal_record(
                metadata.recording_id, p, proposer.backend, proposer.model_id, digest, proposer.checkpoint_sha256
            )
