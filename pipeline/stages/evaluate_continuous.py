"""evaluate_continuous stage: the continuous baseline open loop, as the evaluate stage scores StenoVLA-3D."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import EvaluateParams
from pipeline.stages.evaluate import EvaluationError, evaluate, write_evaluation
from training.continuous import ContinuousPolicy, is_continuous


def evaluate_continuous_checkpoint(
    checkpoint: Path, root: Path, out: Path, metrics: Path, evaluation: EvaluateParams
) -> tuple[str, dict[str, Any]]:
    """Score the baseline of ``checkpoint`` on ``evaluation.split`` and write the report (Semantic ``--``:
    it answers no reasoning); returns (policy name, scores)."""
    if not is_continuous(checkpoint):
        raise EvaluationError(
            f"--checkpoint {checkpoint}: no continuous-baseline checkpoint (dvc repro train_continuous)"
        )
    policy = ContinuousPolicy.from_checkpoint(checkpoint)
    results = evaluate(policy, root, evaluation.split, policy.history, max_decisions=evaluation.max_decisions)
    return policy.name, write_evaluation(results, out, metrics, reasoning_trained=False)
