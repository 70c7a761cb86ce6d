"""The sample's recordings: which phantoms the sample stage simulates and the robot trials reuse."""

from __future__ import annotations

import numpy as np

from pipeline.config import Params
from pipeline.phantom.episode import RecordingSpec
from schemas.vocab import OPENING_SHAPE_CLASSES, Organ


def recording_specs(params: Params) -> list[RecordingSpec]:
    """The sample's recordings: organs alternate, opening shapes cycle through all five."""
    specs = []
    for i in range(params.sample.recordings):
        organ = (Organ.ESOPHAGUS, Organ.COLON)[i % 2]
        rng = np.random.default_rng([params.seed, i])
        specs.append(
            RecordingSpec(
                recording_id=f"sim-{i:03d}-{organ.value}",
                organ=organ,
                opening_shape=OPENING_SHAPE_CLASSES[i % len(OPENING_SHAPE_CLASSES)],
                n_polyps=int(rng.integers(0, params.phantom.max_polyps + 1)),
                n_ulcers=int(rng.integers(0, params.phantom.max_ulcers + 1)),
                seed=int(rng.integers(0, 2**31 - 1)),
            )
        )
    return specs
