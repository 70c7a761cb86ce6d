"""Open-loop replay of the recorded episodes (SPEC §4, Open-loop evaluation).

Each episode is replayed at stride four through a ``Policy`` exactly as at inference: the
decision sees only current and past frames, the instruction, the executed reconstruction
state - set from the *parsed* navigation state by the one rule (``executed_state``), never
from the labels - and the completed geometry of the active interval: the geometry rule
(:class:`pipeline.rules.geometry.GeometryClock`, the runtime's) runs over the decisions' frame
clock on the predicted executed states, so a decision never sees the maps of a request that
would not have returned yet, nor of its own or later frames. A request's maps are the
episode's precomputed ones for its view frames (the estimator's output for those frames); a
view the recording has no map for (a predicted interval outside the labelled one) is left out
of the request, and a request left with no view completes empty. Every generated string goes
through ``parse_output``: a malformed field counts as wrong.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.rules.geometry import GeometryClock
from pipeline.rules.output_format import ParsedOutput, parse_output
from pipeline.rules.reconstruction import executed_state
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.lockstep import lockstep, one_at_a_time
from pipeline.runtime.policy import BatchPolicy, Observation, Policy, PolicyDecision
from schemas.split import SplitDecision
from schemas.vocab import ORIGINAL, ReconstructionState
from training.dataset import EndoCausalDataset


@dataclass(frozen=True)
class OpenLoopStep:
    """One decision: the annotated labels, what the policy said, and how long it took."""

    episode_id: str
    step: int
    target: SplitDecision
    parsed: ParsedOutput
    latency_s: float


@dataclass(frozen=True)
class OpenLoopEpisode:
    """One recorded episode replayed through a policy: its decisions and both reports."""

    episode_id: str
    steps: tuple[OpenLoopStep, ...]
    target_report: EpisodeReport
    predicted_report: EpisodeReport


def episode_decisions(dataset: EndoCausalDataset) -> Iterator[tuple[str, list[SplitDecision]]]:
    """The stride decisions of each recorded (unaugmented) episode, in frame order."""
    by_episode: dict[str, list[SplitDecision]] = defaultdict(list)
    for d in dataset.decisions:
        if not d.is_transition and d.variant == ORIGINAL:
            by_episode[d.episode_id].append(d)
    for episode_id in sorted(by_episode):
        yield episode_id, sorted(by_episode[episode_id], key=lambda d: d.frame_index)


Replay = Generator[Observation, tuple[PolicyDecision, float], OpenLoopEpisode]


def replay_episode(dataset: EndoCausalDataset, episode_id: str, decisions: Sequence[SplitDecision]) -> Replay:
    """One recorded episode's replay: yields each decision's observation, takes the policy's
    answer and its seconds back, returns the episode's results (the policy's memory is the
    caller's: reset it first)."""
    state = ReconstructionState.OFF
    clock = GeometryClock(dataset.geometry)  # the rule the dataset's labels were built with
    frames: list[np.ndarray] = []
    steps: list[OpenLoopStep] = []
    probabilities = {}
    for d in decisions:
        image = dataset.frame(d, d.frame_index)
        clock.poll(d.step)
        clip = dataset.packed(episode_id, clock.available)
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
        decision, latency = yield observation
        parsed = parse_output(decision.text)
        probabilities = decision.report_probabilities
        steps.append(OpenLoopStep(episode_id, d.step, d, parsed, latency))
        frames.append(image)
        if parsed.navigation_state is not None:
            state = executed_state(state, parsed.navigation_state)
        clock.switch(d.frame_index, state)
        clock.maybe_submit(d.step, d.frame_index)
    episode = dataset.episodes[episode_id]
    predicted = EpisodeReport.predicted(probabilities, (s.parsed.opening_shape for s in steps))
    return OpenLoopEpisode(episode_id, tuple(steps), EpisodeReport.target(episode), predicted)


def evaluate_episode(
    policy: Policy, dataset: EndoCausalDataset, episode_id: str, decisions: Sequence[SplitDecision]
) -> OpenLoopEpisode:
    """Replay one recorded episode through ``policy`` (reset first) and collect its results."""
    policy.reset()
    return lockstep({0: replay_episode(dataset, episode_id, decisions)}, one_at_a_time(policy.decide))[0]


def evaluate_lockstep(
    policy: BatchPolicy, dataset: EndoCausalDataset, episodes: Sequence[tuple[str, Sequence[SplitDecision]]]
) -> list[OpenLoopEpisode]:
    """Replay ``episodes`` side by side, each round's decisions answered in one batch
    (``policy.decide_batch``), each episode with its own memory; the results in order."""
    policy.reset()
    replays = {i: replay_episode(dataset, episode_id, decisions) for i, (episode_id, decisions) in enumerate(episodes)}
    results = lockstep(replays, policy.decide_batch)
    return [results[i] for i in range(len(episodes))]
