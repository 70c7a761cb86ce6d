"""Audit stage: re-verify a built dataset and write its report (report.html, violations.json, summary.json).

The checks are ``pipeline.audit``; the report is written to ``out`` whatever the outcome,
so a failing audit still leaves its evidence. ``out`` defaults to ``<dataset>.audit`` beside the
dataset, and a directory holding another dataset's audit is refused, never overwritten.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.audit import audit as run_checks
from pipeline.audit.report import check_report_dir, write_report
from pipeline.audit.run import AuditResult
from pipeline.config import Params


def default_report_dir(dataset: Path) -> Path:
    return dataset.parent / f"{dataset.name}.audit"


def audit(dataset: Path, raw: Path, out: Path | None, params: Params) -> tuple[AuditResult, Path]:
    """Every check on ``dataset`` (built from ``raw``); returns the result and the report's path."""
    out = out if out is not None else default_report_dir(dataset)
    check_report_dir(out, dataset)
    result = run_checks(dataset, raw, params)
    return result, write_report(result, out, params.audit.listed, dataset)
