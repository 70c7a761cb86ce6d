"""Open-loop evaluation on the recorded test episodes (SPEC §4, Open-loop evaluation).

Each test episode is replayed at stride four through a ``Policy`` exactly as at inference:
the decision sees only current and past frames, the instruction, the executed
reconstruction state - set from the *parsed* navigation state by the one rule
(``executed_state``), never from the labels - and the completed geometry of the active
interval (the episode's precomputed maps from the frame the executed state turned ON up to
the current frame). Every generated string goes through ``parse_output``: a malformed
field counts as wrong.

Scores: Semantic = exact match after removing whitespace over the strings of the reasoning
field and the per-step opening shape (one each per decision) and the episode report (one
per episode); Action = exact match of ``motion_action``. Also report accuracy, the
navigation-state accuracy per annotated state, the action confusion matrix and the
per-decision latency.
"""

from __future__ import annotations

import csv
import json
import time
from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pipeline.rules.output_format import ParsedOutput, normalised, parse_output
from pipeline.rules.point_map_pack import pack_point_maps
from pipeline.rules.reconstruction import executed_state
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.policy import Observation, Policy
from schemas.atomic import atomic_path
from schemas.split import SplitDecision
from schemas.vocab import ORIGINAL, NavigationState, ReconstructionState, Split
from training.dataset import EndoCausalDataset


@dataclass(frozen=True)
class StepResult:
    """One decision: the annotated labels, what the policy said, and how long it took."""

    episode_id: str
    step: int
    target: SplitDecision
    parsed: ParsedOutput
    latency_s: float


@dataclass(frozen=True)
class EpisodeResult:
    episode_id: str
    steps: tuple[StepResult, ...]
    target_report: EpisodeReport
    predicted_report: EpisodeReport


def _episode_decisions(dataset: EndoCausalDataset) -> Iterator[tuple[str, list[SplitDecision]]]:
    """The stride decisions of each recorded (unaugmented) episode, in frame order."""
    by_episode: dict[str, list[SplitDecision]] = defaultdict(list)
    for d in dataset.decisions:
        if not d.is_transition and d.variant == ORIGINAL:
            by_episode[d.episode_id].append(d)
    for episode_id in sorted(by_episode):
        yield episode_id, sorted(by_episode[episode_id], key=lambda d: d.frame_index)


def _clip(dataset: EndoCausalDataset, episode_id: str, since: int, frame: int) -> np.ndarray | None:
    """The packed maps of the active interval [since, frame], or None when there are none yet."""
    views = [v for v in dataset.views.get(episode_id, []) if since <= v.frame_index <= frame]
    if not views:
        return None
    return pack_point_maps([dataset.view_map(v) for v in views]).astype(np.float32)


def evaluate_episode(
    policy: Policy, dataset: EndoCausalDataset, episode_id: str, decisions: Sequence[SplitDecision]
) -> EpisodeResult:
    """Replay one recorded episode through ``policy`` (reset first) and collect its results."""
    policy.reset()
    state, on_since = ReconstructionState.OFF, -1
    frames: list[np.ndarray] = []
    steps: list[StepResult] = []
    probabilities = {}
    for d in decisions:
        image = dataset.frame(d, d.frame_index)
        clip = _clip(dataset, episode_id, on_since, d.frame_index) if state is ReconstructionState.ON else None
        observation = Observation(
            step=d.step,
            frame_index=d.frame_index,
            image=image,
            history=tuple(frames[-dataset.history :]),
            instruction=dataset.instruction,
            reconstruction_state=state,
            geometry_available=clip is not None,
            clip=clip,
        )
        start = time.perf_counter()
        decision = policy.decide(observation)
        latency = time.perf_counter() - start
        parsed = parse_output(decision.text)
        probabilities = decision.report_probabilities
        steps.append(StepResult(episode_id, d.step, d, parsed, latency))
        frames.append(image)
        if parsed.navigation_state is not None:
            new_state = executed_state(state, parsed.navigation_state)
            if new_state is ReconstructionState.ON and state is ReconstructionState.OFF:
                on_since = d.frame_index
            state = new_state
    episode = dataset.episodes[episode_id]
    predicted = EpisodeReport.predicted(probabilities, (s.parsed.opening_shape for s in steps))
    return EpisodeResult(episode_id, tuple(steps), EpisodeReport.target(episode), predicted)


class EvaluationError(ValueError):
    """Nothing to evaluate: the split has no recorded episode."""


def evaluate(policy: Policy, root: Path, split: Split = Split.TEST, history: int = 4) -> list[EpisodeResult]:
    """Open-loop results of every episode of ``split`` in the assembled dataset at ``root``."""
    dataset = EndoCausalDataset(root, split, history=history)
    episodes = list(_episode_decisions(dataset))
    if not episodes:
        raise EvaluationError(f"{root}: the {split.value} split has no recorded episode to evaluate (evaluate.split)")
    return [
        evaluate_episode(policy, dataset, episode_id, decisions)
        for episode_id, decisions in tqdm(episodes, desc=f"evaluate {policy.name}", unit="episode")
    ]


def _matches(found: str | None, expected: str) -> bool:
    return found is not None and normalised(found) == normalised(expected)


def scores(results: Sequence[EpisodeResult], reasoning_trained: bool = True) -> dict[str, Any]:
    """Semantic, Action and the finer metrics, as percentages (0-100) and counts.

    A policy trained without reasoning (train.ablation.reasoning: false) has no Semantic score
    (None, the paper's '--'); its opening-shape and report accuracies are still given.
    """
    steps = [s for e in results for s in e.steps]
    if not steps:
        raise ValueError("no decisions to score")
    reasoning = [_matches(s.parsed.reasoning, s.target.reasoning) for s in steps]
    shape = [_matches(s.parsed.opening_shape, s.target.opening_shape) for s in steps]
    report = [e.predicted_report == e.target_report for e in results]
    action = [s.parsed.motion_action is s.target.motion_action for s in steps]
    state_total: Counter[NavigationState] = Counter(s.target.navigation_state for s in steps)
    state_right: Counter[NavigationState] = Counter(
        s.target.navigation_state for s in steps if s.parsed.navigation_state is s.target.navigation_state
    )
    semantic = reasoning + shape + report if reasoning_trained else []

    def percent(hits: Sequence[bool]) -> float:
        return round(100 * sum(hits) / len(hits), 2) if hits else 0.0

    return {
        "semantic": percent(semantic) if reasoning_trained else None,
        "action": percent(action),
        "reasoning": percent(reasoning) if reasoning_trained else None,
        "opening_shape": percent(shape),
        "report": percent(report),
        "navigation_state": percent([s.parsed.navigation_state is s.target.navigation_state for s in steps]),
        "valid_output": percent([s.parsed.valid for s in steps]),
        "per_navigation_state": {
            n.value: round(100 * state_right[n] / state_total[n], 2) for n in NavigationState if state_total[n]
        },
        "decisions": len(steps),
        "episodes": len(results),
        "latency_s": {
            "mean": round(float(np.mean([s.latency_s for s in steps])), 4),
            "p95": round(float(np.percentile([s.latency_s for s in steps], 95)), 4),
        },
    }


def confusion_rows(results: Sequence[EpisodeResult]) -> list[dict[str, str]]:
    """One (actual, predicted) row per decision for DVC's confusion template; unparsable is ``invalid``."""
    return [
        {
            "actual": s.target.motion_action.value,
            "predicted": s.parsed.motion_action.value if s.parsed.motion_action else "invalid",
        }
        for e in results
        for s in e.steps
    ]


def per_state_rows(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    return [{"navigation_state": n, "accuracy": v} for n, v in metrics["per_navigation_state"].items()]


def prediction_rows(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """Every decision's text and parse, for inspection (predictions.jsonl)."""
    return [
        {
            "episode_id": s.episode_id,
            "step": s.step,
            "target_action": s.target.motion_action.value,
            "predicted_action": s.parsed.motion_action.value if s.parsed.motion_action else None,
            "problems": list(s.parsed.problems),
            "text": s.parsed.text,
        }
        for e in results
        for s in e.steps
    ]


def write_evaluation(
    results: Sequence[EpisodeResult], out_dir: Path, metrics_path: Path, reasoning_trained: bool = True
) -> dict[str, Any]:
    """Write metrics (DVC metrics JSON), the confusion and per-state plots and predictions.jsonl."""
    metrics = scores(results, reasoning_trained)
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
