"""Run every audit check on an assembled dataset; a check whose tables are missing or invalid is
skipped (the schema check has already reported why)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.audit.core import CheckResult
from pipeline.audit.labels import events_check, labels_check, review_check
from pipeline.audit.pointmaps import pointmap_check
from pipeline.audit.raw import raw_check
from pipeline.audit.split import split_check
from pipeline.audit.tables import frames_check, info_check, schema_check
from pipeline.config import Params
from pipeline.core.dataset_layout import open_dataset
from schemas.audit import AuditCheck, Violation

_LABEL_INPUTS = ("recordings", "hulls", "events", "frames", "instances", "decisions", "episodes")
NEEDS: dict[AuditCheck, tuple[str, ...]] = {
    AuditCheck.INFO: ("recordings", "episodes", "decisions", "split_assignments", "frames_index", "pointmap_index"),
    AuditCheck.RAW: ("manifest", "recordings", "frames", "excluded_recordings"),
    AuditCheck.FRAMES: ("decisions", "recordings", "frames_index"),
    AuditCheck.SPLIT: ("recordings", "split_assignments", "decisions"),
    AuditCheck.EVENTS: ("recordings", "events"),
    AuditCheck.REVIEW: ("recordings", "instances", "proposals", "hulls"),
    AuditCheck.HULLS: ("recordings", "instances", "proposals", "hulls"),
    AuditCheck.LABELS: (*_LABEL_INPUTS, "augment_variants", "split_assignments"),
    AuditCheck.AUGMENT: (*_LABEL_INPUTS, "augment_variants", "split_assignments"),
    AuditCheck.POINTMAPS: ("pointmap_index", "decisions"),
}
"""The tables each check reads."""


@dataclass(frozen=True)
class AuditResult:
    """What the audit found: every violation (in check order), what it verified, what it skipped."""

    dataset: Path
    raw: Path
    info: Mapping[str, Any]
    violations: tuple[Violation, ...]
    checked: Mapping[str, int]
    skipped: Mapping[AuditCheck, tuple[str, ...]]  # check -> the missing or invalid tables it needs
    p95: tuple[float, ...]  # each point-map view's 95th percentile of valid Z

    @property
    def passed(self) -> bool:
        return not self.violations

    def counts(self) -> dict[AuditCheck, int]:
        found = Counter(v.check for v in self.violations)
        return {c: found[c] for c in AuditCheck}


def audit(root: str | Path, raw: str | Path, params: Params) -> AuditResult:
    """Audit the dataset at ``root`` built from the recordings at ``raw``.

    The dataset is re-derived with the parameters it was built with (meta/params.json);
    ``params`` gives the audit's own settings and the executor.
    """
    ds = open_dataset(root, raw)
    executor = params.executor
    result, valid = schema_check(ds)
    skipped = {c: tuple(sorted(set(needs) - valid)) for c, needs in NEEDS.items() if set(needs) - valid}

    def run(check: AuditCheck) -> bool:
        return check not in skipped

    steps: list[CheckResult] = []
    if run(AuditCheck.INFO):
        steps.append(info_check(ds))
    if run(AuditCheck.RAW):
        steps.append(raw_check(ds, executor))
    if run(AuditCheck.FRAMES):
        steps.append(frames_check(ds))
    if run(AuditCheck.SPLIT):
        steps.append(split_check(ds))
    broken: set[str] = set()
    if run(AuditCheck.EVENTS):
        events, broken = events_check(ds)
        steps.append(events)
    if run(AuditCheck.REVIEW):
        steps.append(review_check(ds, executor))
    if run(AuditCheck.LABELS):
        steps.append(labels_check(ds, executor, broken))
    p95: list[float] = []
    if run(AuditCheck.POINTMAPS):
        views, p95 = pointmap_check(ds, params.audit, executor)
        steps.append(views)
    for step in steps:
        result.extend(step)
    order = list(AuditCheck)
    violations = sorted(result.violations, key=lambda v: order.index(v.check))
    return AuditResult(
        ds.layout.root, ds.raw, ds.info, tuple(violations), dict(sorted(result.checked.items())), skipped, tuple(p95)
    )
