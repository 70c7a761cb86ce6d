"""Errors of the training stages that the user can fix (missing inputs, an empty split)."""

from __future__ import annotations

from schemas.errors import EndoCausalError


class TrainingError(EndoCausalError, ValueError):
    """A training stage cannot run on what it was given; the message names the input."""
