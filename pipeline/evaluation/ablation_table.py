"""The paper's ablation table: one row per setting of the four ``train.ablation`` switches.

Two sources. ``ablation_runs`` reads what ``dvc exp show --json`` prints (DVC 3): a list of
baseline revisions (the workspace first), each with its experiments. Every revision and
experiment whose ``params.yaml`` has ``train.ablation`` and whose metrics include
``metrics/robot_trial_stenovla.json`` (its ``table_i`` row: Semantic and Action open loop, the
seen-phantom success) is a run, and so is its ``metrics/robot_trial_endovla.json`` (the
EndoVLA* baseline: the switches of ``train.endovla``), except where an experiment's file is
its baseline revision's (it did not re-run that stage: the run is the baseline's); for each
setting the newest run counts (the workspace, which has no timestamp, only when nothing
committed has that setting). DVC leaves a metric whose value is null out of its JSON, so a
missing score reads as ``--``.
``dag_runs`` takes the robot-trial metrics of one ``dvc repro`` (each records its checkpoint's
switches): the rows the DAG itself ran.

Rows come in the paper's order (w/o reasoning, persistent memory, temporal memory, geometry
fusion, then the full model), a setting with several switches off after them; a single-switch
row no run has is listed as not run, with the command that makes it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pipeline.evaluation.table_i import COLUMNS, HEADERS, PAPER_ROW, md_row, md_rule, score_cells

SWITCHES = ("reasoning", "persistent_memory", "temporal_memory", "geometry_fusion")  # the paper's row order
METRICS = "metrics/robot_trial_stenovla.json"
SOURCES = {METRICS: "ablation", "metrics/robot_trial_endovla.json": "endovla"}  # metrics file: its train.<switches>
PAPER_ROWS = {  # the paper's ablation table (physical robot, 36 trials per procedure)
    "reasoning": {"semantic": None, "action": 56.5, "esophag": 47.2, "colon": 41.7, "avg": 48.5},
    "persistent_memory": {"semantic": 88.0, "action": 79.2, "esophag": 0.0, "colon": 0.0, "avg": 41.8},
    "temporal_memory": {"semantic": 72.3, "action": 63.1, "esophag": 38.9, "colon": 30.6, "avg": 51.2},
    "geometry_fusion": {"semantic": 85.5, "action": 78.3, "esophag": 0.0, "colon": 0.0, "avg": 41.0},
    None: PAPER_ROW,
}


@dataclass(frozen=True)
class AblationRun:
    """One revision or experiment: its name, when it was made, the switches off, its Table I row."""

    name: str
    timestamp: str | None
    off: tuple[str, ...]  # in SWITCHES order; empty: the full model
    row: dict[str, float | None]


def _run(name: str, timestamp: str | None, switches: Mapping[str, bool], metrics: Mapping[str, Any]) -> AblationRun:
    off = tuple(s for s in SWITCHES if not switches.get(s, True))
    return AblationRun(name, timestamp, off, {c: metrics["table_i"].get(c) for c in COLUMNS})


def _metrics(entry: Mapping[str, Any]) -> dict[str, Any]:
    """Each metrics file's values in one revision or experiment of ``dvc exp show --json``."""
    return {path: m.get("data") for path, m in ((entry.get("data") or {}).get("metrics") or {}).items()}


def _runs(exp_show: Sequence[Mapping[str, Any]]) -> Iterator[AblationRun]:
    for baseline in exp_show:
        inherited = _metrics(baseline)
        experiments = [rev for group in baseline.get("experiments") or [] for rev in group["revs"]]
        for entry in [baseline, *experiments]:
            data = entry.get("data") or {}
            train = (data.get("params") or {}).get("params.yaml", {}).get("data", {}).get("train", {})
            files = _metrics(entry)
            for path, key in SOURCES.items():
                metrics = files.get(path)
                switches = (metrics or {}).get("ablation") or train.get(key)
                if switches is None or not metrics or "table_i" not in metrics:
                    continue
                if entry is not baseline and metrics == inherited.get(path):
                    continue  # the baseline's file, carried along by an experiment that did not re-run it
                yield _run(entry.get("name") or entry["rev"][:7], data.get("timestamp"), switches, metrics)


def dag_runs(trial_metrics: Sequence[Mapping[str, Any]]) -> dict[tuple[str, ...], AblationRun]:
    """The ablation rows of one ``dvc repro``: each trained policy's robot-trial metrics by the
    switches its checkpoint was trained with (the first of a setting counts), named by the policy."""
    runs: dict[tuple[str, ...], AblationRun] = {}
    for metrics in trial_metrics:
        if metrics.get("ablation") is not None:
            run = _run(metrics["policy"], None, metrics["ablation"], metrics)
            runs.setdefault(run.off, run)
    return runs


def ablation_runs(exp_show: Sequence[Mapping[str, Any]]) -> dict[tuple[str, ...], AblationRun]:
    """The newest run of each ablation setting (switches off), the workspace only as a last resort."""
    chosen: dict[tuple[str, ...], AblationRun] = {}
    for run in _runs(exp_show):
        best = chosen.get(run.off)
        if best is None or (run.timestamp or "") > (best.timestamp or ""):
            chosen[run.off] = run
    return chosen


def _label(off: tuple[str, ...]) -> str:
    return "StenoVLA-3D" if not off else "w/o " + " + ".join(s.replace("_", " ") for s in off)


def ablation_table(exp_show: Sequence[Mapping[str, Any]]) -> str:
    """Markdown from the DVC experiments: their ablation rows (each with the run it came from), then the paper's."""
    note = "each a DVC experiment (the newest run of each setting)"
    return runs_table(ablation_runs(exp_show), note)


def runs_table(runs: Mapping[tuple[str, ...], AblationRun], source: str) -> str:
    """Markdown: ``runs``' rows in the paper's order (each with the run it came from; a single switch no
    run has, with the command that makes it), then the paper's rows; ``source`` says where the runs are from."""
    order = [(s,) for s in SWITCHES] + [()]
    order += sorted((off for off in runs if len(off) > 1), key=lambda off: [SWITCHES.index(s) for s in off])
    lines = [md_row(["Method", *HEADERS, "run"]), md_rule(len(HEADERS) + 2)]
    for off in order:
        run = runs.get(off)
        if run is None:
            command = "dvc exp run" + "".join(f" -S train.ablation.{s}=false" for s in off)
            lines.append(md_row([_label(off), *["not run"] * len(HEADERS), f"`{command}`"]))
        else:
            lines.append(md_row([_label(off), *score_cells(run.row), run.name]))
    lines += ["", md_row(["Method (paper, physical robot)", *HEADERS]), md_rule(len(HEADERS) + 1)]
    for switch, row in PAPER_ROWS.items():
        lines.append(md_row([_label((switch,) if switch else ()), *score_cells(row)]))
    note = (
        f"Ablations of StenoVLA-3D (`train.ablation`), {source}: Semantic and Action open loop on "
        "the test episodes, Esophag. and Colon. closed-loop success (%) on the collection phantoms "
        "(metrics/robot_trial_<policy>.json: table_i). The paper's rows are from its physical robot."
    )
    return "\n".join(lines) + "\n\n" + note + "\n"
