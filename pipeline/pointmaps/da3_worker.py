"""Depth Anything 3 worker: one model, many scenes; runs with ``.venv-da3/bin/python``.

DA3's package pins conflict with ours (../shared/MODELS.md), so it lives in its own
environment and this script imports nothing of our package.
``python -P da3_worker.py CHECKPOINT_DIR DEVICE`` (DEVICE: auto, cpu, cuda or cuda:N).

Messages, both ways, are one JSON header line followed by ``nbytes`` bytes of an ``.npz``:

- worker, once loaded: ``{"ready": true, "device": ...}``;
- request: ``{"process_res": int, "nbytes": n}`` + ``frames`` (N, H, W, 3) uint8 RGB, one scene;
- reply: ``{"nbytes": n}`` + ``depth`` and ``conf`` (N, h, w) float32, ``extrinsics``
  (N, 3, 4) world-to-camera (OpenCV) and ``intrinsics`` (N, 3, 3), at the processed
  resolution h x w;
- any failure: ``{"error": message}``; after a failed load the worker exits.

End of input ends the worker. Library output goes to stderr: the protocol owns stdout.
"""

from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path
from typing import IO, Any

import numpy as np

os.environ["DA3_LOG_LEVEL"] = "ERROR"
os.environ["HF_HUB_OFFLINE"] = "1"


def send(stream: IO[bytes], header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> None:
    """Write one message: the header line, then the arrays as an .npz."""
    payload = io.BytesIO()
    if arrays is not None:
        np.savez(payload, **arrays)
    stream.write(json.dumps({**header, "nbytes": payload.tell()}).encode() + b"\n")
    stream.write(payload.getvalue())
    stream.flush()


def receive(stream: IO[bytes]) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """Read one message; None at end of input."""
    line = stream.readline()
    if not line:
        return None
    header = json.loads(line)
    payload = stream.read(header["nbytes"])
    arrays = dict(np.load(io.BytesIO(payload))) if header["nbytes"] else {}
    return header, arrays


def load(checkpoint: Path, device: str) -> Any:
    """The DA3 model of a local checkpoint directory, in eval mode on ``device``.

    A checkpoint whose preset is not built into the package ships it as ``<model_name>.yaml``
    next to its ``config.json``; it is registered before loading.
    """
    import torch
    from depth_anything_3.api import DepthAnything3
    from depth_anything_3.registry import MODEL_REGISTRY

    name = json.loads((checkpoint / "config.json").read_text())["model_name"]
    preset = checkpoint / f"{name}.yaml"
    if name not in MODEL_REGISTRY:
        if not preset.is_file():
            raise ValueError(f"preset {name!r} is neither built into depth_anything_3 nor in {preset}")
        MODEL_REGISTRY[name] = str(preset)
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    elif device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} but CUDA is not available")
    return DepthAnything3.from_pretrained(str(checkpoint)).to(torch.device(device)).eval()


def infer(model: Any, frames: np.ndarray, process_res: int) -> dict[str, np.ndarray]:
    """DA3's depth, confidence and cameras of one scene."""
    prediction = model.inference(list(frames), process_res=process_res)
    if prediction.conf is None or prediction.extrinsics is None:
        raise ValueError("this checkpoint predicts no confidence or cameras (a mono or metric variant?)")
    return {
        "depth": prediction.depth.astype(np.float32),
        "conf": prediction.conf.astype(np.float32),
        "extrinsics": prediction.extrinsics[:, :3, :4].astype(np.float32),
        "intrinsics": prediction.intrinsics.astype(np.float32),
    }


def main(checkpoint: Path, device: str) -> int:
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    try:
        model = load(checkpoint, device)
    except Exception as exc:
        send(out, {"error": f"cannot load a DA3 checkpoint from {checkpoint}: {type(exc).__name__}: {exc}"})
        return 1
    send(out, {"ready": True, "device": str(next(model.parameters()).device)})
    while (message := receive(sys.stdin.buffer)) is not None:
        header, arrays = message
        try:
            reply = infer(model, arrays["frames"], header["process_res"])
        except Exception as exc:
            send(out, {"error": f"{type(exc).__name__}: {exc}"})
        else:
            send(out, {}, reply)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), sys.argv[2]))
