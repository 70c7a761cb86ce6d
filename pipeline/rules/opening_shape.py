"""Opening shape: the annotator's episode-level class, and the per-step target (SPEC §3.11)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

from schemas.errors import EndoCausalError
from schemas.vocab import OpeningShape


class OpeningShapeError(EndoCausalError, ValueError):
    """An episode has no opening-shape class, or conflicting ones."""


def episode_opening_shape(episode_id: str, shapes: Iterable[OpeningShape | None]) -> OpeningShape:
    """The one class the annotator set on the episode's stenosis instances."""
    found = Counter(s for s in shapes if s is not None)
    if not found:
        raise OpeningShapeError(f"episode {episode_id}: no stenosis instance carries an opening_shape")
    if len(found) > 1:
        listed = ", ".join(f"{s.value} ({n})" for s, n in sorted(found.items()))
        raise OpeningShapeError(f"episode {episode_id}: conflicting opening shapes: {listed}")
    return next(iter(found))


def step_opening_shape(shape: OpeningShape, geometry_available: bool) -> OpeningShape:
    """o_k: the episode's class where geometry is available at the step, else not observable."""
    return shape if geometry_available else OpeningShape.NOT_OBSERVABLE
