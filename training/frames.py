"""Frame resizing shared by the loader (once per rendered frame) and the policies, and the frames a decision shows."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor


def resize(frames: Tensor, size: tuple[int, int]) -> Tensor:
    """uint8 (..., 3, H, W) -> uint8 (..., 3, *size), antialiased bilinear; unchanged when already that size."""
    if tuple(frames.shape[-2:]) == tuple(size):
        return frames
    batch = frames.reshape(-1, *frames.shape[-3:]).float()
    scaled = F.interpolate(batch, size=size, mode="bilinear", antialias=True, align_corners=False)
    return scaled.round().clamp(0, 255).to(torch.uint8).reshape(*frames.shape[:-2], *size)


def pad_history(frames: Sequence[Tensor], current: Tensor, history: int) -> list[Tensor]:
    """The last ``history`` frames, the earliest repeated at the start (the current one when there are none)."""
    previous = list(frames)[-history:] if history else []
    pad = previous[0] if previous else current
    return [pad] * (history - len(previous)) + previous


def decision_frames(current: np.ndarray, past: Sequence[np.ndarray], history: int, size: tuple[int, int]) -> Tensor:
    """What a policy sees at a decision: uint8 (history + 1, 3, *size), :func:`pad_history` of the
    ``past`` RGB (H, W, 3) frames, then ``current``."""
    frame = torch.from_numpy(np.ascontiguousarray(current)).permute(2, 0, 1)
    previous = [torch.from_numpy(np.ascontiguousarray(p)).permute(2, 0, 1) for p in past]
    return resize(torch.stack([*pad_history(previous, frame, history), frame]), size)
