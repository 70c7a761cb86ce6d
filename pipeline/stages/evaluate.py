"""Open-loop evaluation stage (SPEC §4, Open-loop evaluation): replay the recorded episodes of a
split through a policy (``pipeline.evaluation.open_loop``), score them
(``pipeline.evaluation.scores``) and write the metrics, plots and predictions. A trained
StenoVLA-3D's metrics also say whether it reads its frames (``training.frame_reading``).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from pipeline.config import EvaluateParams
from pipeline.evaluation.open_loop import OpenLoopEpisode, episode_decisions, evaluate_episode, evaluate_lockstep
from pipeline.evaluation.scores import confusion_rows, per_state_rows, prediction_rows, scores
from pipeline.runtime.policy import BatchPolicy, Policy
from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError
from schemas.vocab import Split
from training.config import TrainParams
from training.dataset import EndoCausalDataset


class EvaluationError(EndoCausalError, ValueError):
    """Nothing to evaluate: the split has no recorded episode."""


def evaluate(
    policy: Policy, root: Path, split: Split, history: int, lockstep: int = 1, max_decisions: int | None = None
) -> list[OpenLoopEpisode]:
    """Open-loop results of every episode of ``split`` in the assembled dataset at ``root`` (of each,
    its first ``max_decisions`` decisions, if given), each observation showing at most ``history``
    previous decision frames; a batching policy replays ``lockstep`` episodes side by side (the same
    results as one at a time, faster)."""
    dataset = EndoCausalDataset(root, split, history=history)
    episodes = [(episode, decisions[:max_decisions]) for episode, decisions in episode_decisions(dataset)]
    if not episodes:
        raise EvaluationError(f"{root}: the {split.value} split has no recorded episode to evaluate (evaluate.split)")
    size = lockstep if isinstance(policy, BatchPolicy) else 1
    results: list[OpenLoopEpisode] = []
    with tqdm(total=len(episodes), desc=f"evaluate {policy.name}", unit="episode") as progress:
        for first in range(0, len(episodes), size):
            group = episodes[first : first + size]
            if isinstance(policy, BatchPolicy):
                results.extend(evaluate_lockstep(policy, dataset, group))
            else:
                results.extend(evaluate_episode(policy, dataset, *episode) for episode in group)
            progress.update(len(group))
    return results


def write_evaluation(
    results: Sequence[OpenLoopEpisode],
    out_dir: Path,
    metrics_path: Path,
    reasoning_trained: bool = True,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write metrics (DVC metrics JSON, with ``extra`` beside the scores), the confusion and
    per-state plots and predictions.jsonl."""
    metrics = {**scores(results, reasoning_trained), **(extra or {})}
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        _write_csv(tmp / "confusion.csv", ("actual", "predicted"), confusion_rows(results))
        _write_csv(tmp / "per_navigation_state.csv", ("navigation_state", "accuracy"), per_state_rows(metrics))
        with (tmp / "predictions.jsonl").open("w") as f:
            for row in prediction_rows(results):
                f.write(json.dumps(row, sort_keys=True) + "\n")
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(metrics_path) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(header), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)


def evaluate_checkpoint(
    checkpoint: Path, root: Path, out: Path, metrics: Path, train: TrainParams, evaluation: EvaluateParams
) -> tuple[str, dict[str, Any]]:
    """The evaluate stage: score a trained StenoVLA-3D on ``evaluation.split`` (params ``evaluate``), decoding by
    ``train``, and write the report; returns (policy name, scores)."""
    if not checkpoint.is_dir():
        raise EvaluationError(f"--checkpoint {checkpoint}: no such directory (train it with dvc repro train)")
    from training.frame_reading import frame_reading
    from training.policy import StenoVLAPolicy

    policy = StenoVLAPolicy.from_checkpoint(checkpoint, train)
    results = evaluate(policy, root, evaluation.split, policy.history, evaluation.lockstep, evaluation.max_decisions)
    reading = frame_reading(policy.model, root, evaluation.split, train.seed)
    scores = write_evaluation(
        results,
        out,
        metrics,
        reasoning_trained=policy.model.spec.ablation.reasoning,
        extra={"frame_reading": reading.as_metrics()},
    )
    return policy.name, scores
