"""Recordings' video: decoded frame by frame (never the whole video in memory), encoded as mp4."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np


def iter_video_frames(path: str | Path) -> Iterator[np.ndarray]:
    """Yield each frame of a video as RGB uint8 (H, W, 3), in order."""
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not capture.isOpened():
        raise ValueError(f"{path}: cannot open the video")
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    finally:
        capture.release()


VIDEO_FOURCC = "mp4v"


def write_video(frames_rgb: np.ndarray, fps: int, path: Path) -> None:
    """Encode RGB frames as an mp4 (OpenCV's FFmpeg backend, 'mp4v')."""
    t, h, w, _ = frames_rgb.shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), fps, (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"{path}: OpenCV cannot open an mp4 writer")
    for frame in frames_rgb:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
