"""Records of the dataset audit (``endocausal audit``): one row per violation found."""

from __future__ import annotations

from enum import StrEnum
from typing import ClassVar

from pydantic import Field

from schemas.records import NonEmpty, Record


class AuditCheck(StrEnum):
    """The audit's checks, in the order they run (what each verifies: ``CHECK_DESCRIPTIONS``)."""

    SCHEMA = "schema"
    INFO = "info"
    RAW = "raw"
    FRAMES = "frames"
    SPLIT = "split"
    EVENTS = "events"
    REVIEW = "review"
    HULLS = "hulls"
    LABELS = "labels"
    AUGMENT = "augment"
    POINTMAPS = "pointmaps"


CHECK_DESCRIPTIONS: dict[AuditCheck, str] = {
    AuditCheck.SCHEMA: "every table present and valid against its record model, row by row",
    AuditCheck.INFO: "meta/info.json (counts, splits, params hash, version) against the tables and meta/params.json",
    AuditCheck.RAW: (
        "raw files against the manifest (size, sha256); recordings and command log against the raw files; "
        "every raw recording in the dataset or left out with its reason"
    ),
    AuditCheck.FRAMES: "the frames index against the decisions; frames/<recording>.npy shapes",
    AuditCheck.SPLIT: "split assignments re-derived from the seed; every decision in its recording's split; leakage",
    AuditCheck.EVENTS: "each recording's event timeline in SPEC 3.5 order, each required event once",
    AuditCheck.REVIEW: "each reviewed instance's proposal exists on its frame; IoU and status recomputed",
    AuditCheck.HULLS: "hulls re-derived from the reviewed instances",
    AuditCheck.LABELS: "decisions and episodes re-derived by the labelling rules from hulls, events and commands",
    AuditCheck.AUGMENT: "variants re-drawn from their seeds; their labels re-derived from the stored transforms",
    AuditCheck.POINTMAPS: "point-map views, estimator, file shapes, masks and scaling (p95 of valid Z = 1)",
}


class Violation(Record):
    """One thing the audit found wrong: where (table, episode, step, row, field), expected and found."""

    SCHEMA_NAME: ClassVar[str] = "AuditViolation"
    SORT_KEY: ClassVar[tuple[str, ...]] = ("check",)

    check: AuditCheck
    table: NonEmpty = Field(description="table name, or file relative to the dataset (or raw) root")
    episode: str | None = None
    step: int | None = None
    row: str | None = Field(None, description="the row's key where step does not name it (frame, annotation, file)")
    field: NonEmpty
    expected: str
    found: str

    def __str__(self) -> str:
        where = " ".join(
            part
            for part in (
                self.table,
                f"episode {self.episode}" if self.episode else "",
                f"step {self.step}" if self.step is not None else "",
                f"({self.row})" if self.row else "",
            )
            if part
        )
        return f"[{self.check}] {where}: {self.field}: expected {self.expected}, found {self.found}"
