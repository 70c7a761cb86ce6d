"""The base of every params.yaml section model: unknown keys are errors, values are frozen."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """One params.yaml section (or subsection): strict and immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)
