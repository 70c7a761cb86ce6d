"""Device choice, dtypes and seeding shared by the training stages, the policy and the benchmark."""

from __future__ import annotations

import torch

from schemas.vocab import Precision

DTYPES = {Precision.FLOAT32: torch.float32, Precision.BFLOAT16: torch.bfloat16, Precision.FLOAT16: torch.float16}


def resolve_device(name: str) -> torch.device:
    """``auto``: the first CUDA device when there is one, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def seed_everything(seed: int) -> None:
    """Seed torch and ask for deterministic kernels (warning where an op has none)."""
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
