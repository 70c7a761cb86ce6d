"""Small real inputs for the review tests: recordings' metadata and proposals from masks."""

from __future__ import annotations

import numpy as np

from annotator.masks import encode_coco_rle, mask_bbox
from pipeline.propose import proposal_id
from schemas.records import Intrinsics, Proposal, RecordingMetadata, RecordingSource
from schemas.vocab import InstanceClass, Organ, ProposerBackend

WIDTH, HEIGHT, FRAMES = 64, 48, 10


def metadata(recording_id: str = "rec-a") -> RecordingMetadata:
    return RecordingMetadata(
        recording_id=recording_id,
        organ=Organ.COLON,
        fps=20,
        width=WIDTH,
        height=HEIGHT,
        frame_count=FRAMES,
        intrinsics=Intrinsics(fx=40, fy=40, cx=32, cy=24),
        source=RecordingSource.SIMULATED,
        device="phantom-simulator",
    )


def box_mask(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[y0:y1, x0:x1] = True
    return mask


def proposal(
    mask: np.ndarray, frame: int, track: int, cls: InstanceClass = InstanceClass.POLYP, recording_id: str = "rec-a"
) -> Proposal:
    rle = encode_coco_rle(mask)
    return Proposal(
        proposal_id=proposal_id(recording_id, ProposerBackend.CLASSICAL, track, frame),
        recording_id=recording_id,
        frame_index=frame,
        track_id=track,
        instance_class=cls,
        mask_rle=rle.counts,
        mask_height=rle.height,
        mask_width=rle.width,
        bbox=mask_bbox(mask),
        area=int(mask.sum()),
        score=0.8,
        backend=ProposerBackend.CLASSICAL,
        model_id="test",
        params_hash="0" * 8,
    )
