"""The audit's outputs: ``report.html`` (summary, checks, figures, violations), ``violations.json``
(every violation) and ``summary.json`` (counts, a DVC metrics file). Deterministic bytes."""

from __future__ import annotations

import base64
import html
import io
import json
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pipeline.audit.run import AuditResult
from pipeline.rules import RULE_VERSION
from schemas.atomic import atomic_path
from schemas.audit import CHECK_DESCRIPTIONS, AuditCheck
from schemas.errors import EndoCausalError

REPORT, VIOLATIONS, SUMMARY = "report.html", "violations.json", "summary.json"


class AuditError(EndoCausalError):
    """The audit cannot write where it was asked to."""


_TOP_EPISODES = 15

_STYLE = """body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse;margin:1em 0}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top;font-size:90%}
.pass{color:#1a7f37}.fail{color:#cf222e}.skip{color:#9a6700}code{font-size:90%}"""


def summary(result: AuditResult, dataset: str) -> dict[str, object]:
    """The numbers of the audit, as the DVC metrics file holds them, and which dataset it audited
    (its path relative to the report's directory, so the file is the same in every clone)."""
    counts = result.counts()
    return {
        "dataset": dataset,
        "passed": result.passed,
        "rule_version": RULE_VERSION,  # the rules every label was re-derived with
        "violations": {"total": len(result.violations), **{c.value: counts[c] for c in AuditCheck}},
        "checked": dict(result.checked),
        "skipped_checks": len(result.skipped),
    }


def _png(fig: Figure) -> str:
    """The figure as base64 PNG, without pyplot (no global state) and without a timestamp."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight", metadata={"Software": None})
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _axes(height: float) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(6, height))
    return fig, fig.subplots()


def _figures(result: AuditResult) -> list[tuple[str, str]]:
    """(caption, base64 PNG) of each figure."""
    counts = result.counts()
    fig, ax = _axes(3.2)
    names = [c.value for c in AuditCheck][::-1]
    ax.barh(names, [counts[AuditCheck(n)] for n in names], color="#cf222e")
    ax.set_xlabel("violations")
    figures = [("Violations per check", _png(fig))]

    by_episode = Counter(v.episode for v in result.violations if v.episode)
    if by_episode:
        top = sorted(by_episode.items(), key=lambda kv: (-kv[1], kv[0]))[:_TOP_EPISODES][::-1]
        fig, ax = _axes(0.6 + 0.25 * len(top))
        ax.barh([e for e, _ in top], [n for _, n in top], color="#9a6700")
        ax.set_xlabel("violations")
        figures.append((f"Episodes with the most violations (top {_TOP_EPISODES})", _png(fig)))

    if result.p95:
        fig, ax = _axes(3)
        ax.hist(result.p95, bins=40, color="#0969da")
        ax.axvline(1.0, color="black", linewidth=1)
        ax.set_xlabel("95th percentile of valid Z per stored view (SPEC 3.16: 1)")
        ax.set_ylabel("views")
        figures.append(("Point-map scaling", _png(fig)))

    checked = sorted(result.checked.items())
    fig, ax = _axes(0.6 + 0.25 * len(checked))
    ax.barh([k for k, _ in checked][::-1], [n for _, n in checked][::-1], color="#1a7f37")
    ax.set_xscale("log")
    ax.set_xlabel("items verified (log scale)")
    figures.append(("What the audit verified", _png(fig)))
    return figures


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{cell}</td>" for cell in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _html(result: AuditResult, listed: int) -> str:
    e = html.escape
    counts = result.counts()
    verdict = (
        '<span class="pass">PASSED</span>'
        if result.passed
        else f'<span class="fail">FAILED: {len(result.violations)} violation(s)</span>'
    )
    info = result.info
    facts = [
        ("dataset", f"<code>{e(str(result.dataset))}</code>"),
        ("raw recordings", f"<code>{e(str(result.raw))}</code>"),
        ("dataset version", e(str(info.get("version")))),
        ("code version", f"<code>{e(str(info.get('code_version')))}</code>"),
        ("parameters hash", f"<code>{e(str(info.get('params_hash')))}</code>"),
    ]

    def status(check: AuditCheck) -> str:
        if check in result.skipped:
            return f'<span class="skip">skipped: needs {e(", ".join(result.skipped[check]))}</span>'
        return '<span class="pass">pass</span>' if not counts[check] else f'<span class="fail">{counts[check]}</span>'

    checks = [(e(c.value), e(CHECK_DESCRIPTIONS[c]), status(c)) for c in AuditCheck]
    verified = [(e(k), f"{n:,}") for k, n in sorted(result.checked.items())]
    figures = "".join(
        f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{png}"><figcaption>{e(caption)}</figcaption>'
        "</figure>"
        for caption, png in _figures(result)
    )
    shown = result.violations[:listed]
    rows = [
        (e(v.check), e(v.table), e(v.episode or ""), "" if v.step is None else v.step, e(v.row or ""), e(v.field))
        + (f"<code>{e(v.expected)}</code>", f"<code>{e(v.found)}</code>")
        for v in shown
    ]
    more = len(result.violations) - len(shown)
    listing = (
        _table(("check", "table", "episode", "step", "row", "field", "expected", "found"), rows)
        + (f"<p>... and {more} more in <code>{VIOLATIONS}</code>.</p>" if more else "")
        if result.violations
        else "<p>None.</p>"
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>EndoCausal audit</title><style>{_STYLE}</style></head>
<body>
<h1>EndoCausal audit: {verdict}</h1>
<p>Labels re-derived with the rules <code>{RULE_VERSION}</code>.</p>
{_table(("", ""), facts)}
<h2>Checks</h2>
{_table(("check", "what it verifies", "violations"), checks)}
<h2>Verified</h2>
{_table(("items", "count"), verified)}
<h2>Figures</h2>
{figures}
<h2>Violations</h2>
{listing}
</body></html>
"""


def audited_from(out_dir: Path, dataset: Path) -> str:
    """How ``out_dir``'s summary names ``dataset``: its path relative to ``out_dir``."""
    return Path(os.path.relpath(dataset.resolve(), out_dir.resolve())).as_posix()


def check_report_dir(out_dir: Path, dataset: Path) -> None:
    """Refuse an ``out_dir`` that holds the audit of another dataset (it would be replaced)."""
    previous = out_dir / SUMMARY
    if not previous.is_file():
        return
    try:
        audited = json.loads(previous.read_text()).get("dataset")
    except (json.JSONDecodeError, AttributeError):
        audited = None
    if audited is not None and audited != audited_from(out_dir, dataset):
        raise AuditError(
            f"{out_dir} holds the audit of {(out_dir / audited).resolve()}, not of {dataset.resolve()}: "
            "pass another --out (by default the report goes beside the audited dataset)"
        )


def write_report(result: AuditResult, out_dir: Path, listed: int, dataset: Path) -> Path:
    """Write the three files into ``out_dir`` (each atomically); returns the report's path."""
    documents = {
        VIOLATIONS: json.dumps([v.model_dump(mode="json") for v in result.violations], indent=1) + "\n",
        SUMMARY: json.dumps(summary(result, audited_from(out_dir, dataset)), indent=2) + "\n",
        REPORT: _html(result, listed),
    }
    for name, text in documents.items():
        with atomic_path(out_dir / name) as tmp:
            tmp.write_text(text)
    return out_dir / REPORT
