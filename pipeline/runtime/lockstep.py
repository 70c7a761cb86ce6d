"""Several episodes driven in lockstep through one policy (the closed loop and open-loop replay).

An episode is a generator: it yields each decision's :class:`Observation`, is sent back the
policy's :class:`PolicyDecision` with the seconds it took, and returns its result. Each round,
the observations of every episode still running go to the policy as one batch
(``decide_batch``, keyed by episode), so a model answers them in one forward pass; an episode's
own course does not depend on the others. A failure anywhere is raised into every running episode (each
stops its actuator and its geometry work) before it propagates.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Hashable, Mapping
from typing import TypeVar

from pipeline.runtime.policy import Observation, PolicyDecision

K = TypeVar("K", bound=Hashable)
R = TypeVar("R")
Episode = Generator[Observation, tuple[PolicyDecision, float], R]
DecideBatch = Callable[[Mapping[K, Observation]], Mapping[K, PolicyDecision]]


def one_at_a_time(decide: Callable[[Observation], PolicyDecision]) -> DecideBatch:
    """A single-observation ``decide`` as a batch policy (each observation in turn)."""
    return lambda observations: {key: decide(observation) for key, observation in observations.items()}


def lockstep(episodes: Mapping[K, Episode[R]], decide_batch: DecideBatch) -> dict[K, R]:
    """Run ``episodes`` to their ends, each round's decisions in one ``decide_batch`` call; each
    decision is sent the wall time of the call that answered it. The results by key."""
    results: dict[K, R] = {}
    waiting: dict[K, Observation] = {}
    running = dict(episodes)
    try:
        for key, episode in running.items():
            _advance(key, episode, None, waiting, results)
        while waiting:
            start = time.perf_counter()
            decisions = decide_batch(dict(waiting))
            seconds = time.perf_counter() - start
            for key in list(waiting):
                _advance(key, running[key], (decisions[key], seconds), waiting, results)
    except BaseException as exc:
        for key in list(waiting):  # each stops its actuator and its geometry work, naming the cause
            try:
                running[key].throw(exc)
            except BaseException:
                pass
        raise
    return results


def _advance(
    key: K,
    episode: Episode[R],
    answer: tuple[PolicyDecision, float] | None,
    waiting: dict[K, Observation],
    results: dict[K, R],
) -> None:
    """Send ``answer`` (None: start the episode) and note its next observation or its result."""
    waiting.pop(key, None)
    try:
        waiting[key] = episode.send(answer) if answer is not None else next(episode)
    except StopIteration as done:
        results[key] = done.value
