"""``endocausal audit``: re-verify a built dataset so that a broken or tampered one never passes.

Checks (``schemas.audit.AuditCheck``, in order): every table against its schema; meta/info.json
against the tables; raw files against the manifest; stored frames; the split (re-derived
assignments, each decision's split, leakage); each recording's event order; reviewed
instances against their proposals and hulls against the instances; every decision and
episode re-derived by the labelling code; augmented variants re-drawn from their seeds and
relabelled from their stored transforms; point-map views, shapes, masks and scaling. Each
violation names its check, table, episode, step (or row), field, what was expected and what
was found. ``pipeline.audit.report`` writes the report.
"""

from pipeline.audit.run import AuditResult, audit
from pipeline.core.dataset_layout import DatasetDirError as AuditError

__all__ = ["AuditError", "AuditResult", "audit"]
