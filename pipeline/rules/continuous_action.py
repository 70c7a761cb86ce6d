"""A continuous motor-command vector as a discrete motion action (the paper's pi0.5 comparison).

A policy that regresses the four-motor vector ``(yaw, pitch, axial_a, axial_b)`` is scored
with the discrete actions' exact match by mapping each vector to the closest canonical one
(:data:`pipeline.rules.motor_command.MOTOR_COMMANDS`): a vector whose length is below the
deadband ``tau`` is ``stop``; otherwise the action whose canonical vector has the highest
cosine similarity, ties going to the earlier action in the vocabulary's order. ``tau`` is
chosen on the validation split (:func:`choose_deadband`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.rules.motor_command import MOTOR_COMMANDS
from schemas.vocab import MotionAction

MOVING: tuple[MotionAction, ...] = tuple(a for a in MotionAction if a is not MotionAction.STOP)
_UNIT = np.array([MOTOR_COMMANDS[a] for a in MOVING], dtype=np.float64)
_UNIT /= np.linalg.norm(_UNIT, axis=1, keepdims=True)
_TIE = 1e-9  # cosines this close count as equal (float rounding), so the vocabulary's order decides


def nearest_actions(vectors: np.ndarray, tau: float) -> list[MotionAction]:
    """The discrete action of each continuous command vector in ``vectors`` (N, 4)."""
    v = np.asarray(vectors, dtype=np.float64).reshape(-1, 4)
    norms = np.linalg.norm(v, axis=1)
    cosine = (v @ _UNIT.T) / np.maximum(norms, np.finfo(float).tiny)[:, None]
    best = np.argmax(cosine >= cosine.max(axis=1, keepdims=True) - _TIE, axis=1)  # the first of the tied
    return [MotionAction.STOP if n < tau else MOVING[i] for n, i in zip(norms, best)]


def nearest_action(vector: Sequence[float], tau: float) -> MotionAction:
    """:func:`nearest_actions` of one vector."""
    return nearest_actions(np.asarray(vector)[None], tau)[0]


def choose_deadband(vectors: np.ndarray, labels: Sequence[MotionAction], candidates: Sequence[float]) -> float:
    """The deadband among ``candidates`` whose mapping of the validation ``vectors`` (N, 4)
    matches ``labels`` most often; the smallest of the best on a tie."""
    v = np.asarray(vectors, dtype=np.float64).reshape(-1, 4)
    if not len(candidates) or not len(v) or len(v) != len(labels):
        raise ValueError(
            f"choose_deadband: {len(v)} vectors, {len(labels)} labels, {len(candidates)} candidates "
            "(needs as many labels as vectors, and at least one of each)"
        )
    norms = np.linalg.norm(v, axis=1)
    stop = np.array([label is MotionAction.STOP for label in labels])
    moving_right = np.array([a is b for a, b in zip(nearest_actions(v, 0.0), labels)])
    taus = np.sort(np.asarray(candidates, dtype=np.float64))
    below = norms[None] < taus[:, None]  # (candidates, N): mapped to stop
    matches = np.where(below, stop[None], moving_right[None]).sum(axis=1)
    return float(taus[int(np.argmax(matches))])  # argmax: the first, i.e. smallest, of the best
