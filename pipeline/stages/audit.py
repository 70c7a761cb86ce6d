"""Audit stage: re-verify a built dataset and write its report (report.html, violations.json, summary.json).

The checks are ``pipeline.audit``; the report is written to ``out`` whatever the outcome,
so a failing audit still leaves its evidence.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.audit import audit as run_checks
from pipeline.audit.report import write_report
from pipeline.audit.run import AuditResult
from pipeline.config import Params


def audit(dataset: Path, raw: Path, out: Path, params: Params) -> tuple[AuditResult, Path]:
    """Every check on ``dataset`` (built from ``raw``); returns the result and the report's path."""
    result = run_checks(dataset, raw, params)
    return result, write_report(result, out, params.audit.listed)
