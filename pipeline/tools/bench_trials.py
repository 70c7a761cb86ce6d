"""``endocausal bench trials``: StenoVLA-3D trials one at a time against the same trials in lockstep."""

from __future__ import annotations

import json
import time
from pathlib import Path

from pipeline.config import Params
from pipeline.evaluation.trials import trial_specs
from pipeline.stages.robot_trial import PolicySpec, sim_trials
from schemas.vocab import PolicyName


def _texts(out: Path, trial_id: str) -> list[str]:
    return [d["text"] for d in json.loads((out / f"{trial_id}.json").read_text())["decisions"]]


def bench_trials(params: Params, checkpoint: Path, trials: int, out: Path) -> list[str]:
    """Wall time of the first ``trials`` simulated trials with the checkpoint's policy, one
    process, first one at a time (before lockstep), then side by side in one batch; and whether
    every trial made the same decisions both ways."""
    specs = trial_specs(params)[:trials]
    policy = PolicySpec(PolicyName.STENOVLA, checkpoint)
    alone, together = out / "one-at-a-time", out / "lockstep"
    alone.mkdir(parents=True, exist_ok=True)
    together.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    for spec in specs:
        sim_trials([spec], policy, params, alone)
    single = time.perf_counter() - start
    start = time.perf_counter()
    sim_trials(specs, policy, params, together)
    batched = time.perf_counter() - start
    same = sum(_texts(alone, s.trial_id) == _texts(together, s.trial_id) for s in specs)
    decisions = sum(len(_texts(together, s.trial_id)) for s in specs)
    return [
        f"trials ({checkpoint}, {len(specs)} trials, {decisions} decisions, "
        f"{params.train.decode.max_new_tokens} new tokens at most): one at a time {single:.1f} s, "
        f"in lockstep {batched:.1f} s (x{single / batched:.1f}); the same decisions in {same} of {len(specs)} trials"
    ]
