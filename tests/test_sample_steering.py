"""The embedded sample asks a policy to steer (issue #13): the stages from `sample` to `labels`
with the project's params.yaml (the demo's 6 recordings), then the shares of the original
episodes' stride decisions against the targets (slow)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.config import load_params
from pipeline.core.steering_stats import steering_stats
from schemas.records import Decision
from schemas.tables import read_records
from schemas.vocab import STEERING_ACTIONS, MotionAction
from tests.project_copy import BIN, ROOT, run

FORWARD_MAX = 0.65
STEERING_MIN = 0.20  # the eight steering actions together
EACH_STEERING_MIN = 0.01
BACKWARD_MIN = 0.02


def _labels(out: Path) -> Path:
    """decisions.parquet of the sample, built by the real stage commands into ``out``."""
    params = str(ROOT / "params.yaml")
    steps = [
        ["sample", "--out", out / "raw", "--annotations", out / "cvat", "--groundtruth", out / "groundtruth"],
        ["ingest", "--raw", out / "raw", "--out", out / "ingest"],
        ["propose", "--ingest", out / "ingest", "--raw", out / "raw", "--out", out / "proposals.parquet"],
        ["review-import", "--reviewed", out / "cvat", "--ingest", out / "ingest"]
        + ["--proposals", out / "proposals.parquet", "--out", out / "review"],
        ["hulls", "--instances", out / "review/instances.parquet", "--out", out / "hulls.parquet"],
        ["labels", "--hulls", out / "hulls.parquet", "--review", out / "review", "--ingest", out / "ingest"]
        + ["--out", out / "labels"],
    ]
    for command, *args in steps:
        run([str(BIN / "endocausal"), command, "--params", params, *map(str, args)], ROOT)
    return out / "labels/decisions.parquet"


@pytest.mark.slow
def test_the_sample_asks_a_policy_to_steer(tmp_path):
    params = load_params(ROOT / "params.yaml")
    decisions = [d for d in read_records(_labels(tmp_path), Decision) if not d.is_transition]
    stats = steering_stats(decisions, params.labels.tau_a)
    shares = {a: c["share"] for a, c in stats["motion_action"].items()}
    print(
        f"\n{params.sample.recordings} recordings, {stats['decisions']} stride decisions of original episodes: "
        f"steering {stats['steering_share']:.1%}; "
        + ", ".join(f"{a} {s:.1%}" for a, s in shares.items())
        + f"; Chebyshev offset {stats['target_offset']['chebyshev_px']}"
    )
    assert shares[MotionAction.FORWARD] <= FORWARD_MAX
    assert stats["steering_share"] >= STEERING_MIN
    assert all(shares[a] >= EACH_STEERING_MIN for a in STEERING_ACTIONS), "every steering action is asked for"
    assert shares[MotionAction.BACKWARD] >= BACKWARD_MIN
