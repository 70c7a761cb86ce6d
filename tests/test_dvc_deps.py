"""dvc.yaml's code deps against what each stage's command imports, and the layering of the packages."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from pipeline.tools.dvc_deps import ImportGraph, StageDeps, compact, stage_deps

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stages() -> list[StageDeps]:
    return stage_deps(ROOT)


@pytest.fixture(scope="module")
def graph() -> ImportGraph:
    return ImportGraph(ROOT)


def test_every_stage_depends_on_the_code_it_runs_and_no_other(stages):
    stale = {s.stage: {"missing": s.missing, "unused": s.unused} for s in stages if s.missing or s.unused}
    assert not stale, f"dvc.yaml's code deps are stale (fix with `endocausal dvc-deps --write`): {stale}"


def test_the_closure_follows_lazy_imports_and_the_types_of_a_record(stages):
    by_name = {s.stage: s for s in stages}
    evaluate = by_name["evaluate"].closure
    assert {"training/memory.py", "training/fusion.py", "training/dataset.py", "schemas/records.py"} <= evaluate
    assert "pipeline/stages/labels.py" not in evaluate and "pipeline/cli/tools.py" not in evaluate
    assert "pipeline/rules/point_map_pack.py" in by_name["train"].closure
    assert all("schemas/records.py" in s.closure for s in stages if s.stage != "results")


def test_each_stage_command_runs_the_stage_module_named_after_it(stages):
    import yaml

    dag = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    by_name = {s.stage: s for s in stages}
    for name, body in dag.items():
        subcommand = shlex.split(body.get("do", body)["cmd"])[1].replace("-", "_")
        assert name.startswith(subcommand), f"stage {name} runs `endocausal {subcommand}`"
        assert f"pipeline/stages/{subcommand}.py" in by_name[name].closure, name


def _imports(graph: ImportGraph, prefix: str) -> dict[str, set[str]]:
    return {m: set(graph.direct(m)) for m in graph.files if m == prefix or m.startswith(prefix + ".")}


@pytest.mark.parametrize(
    ("layer", "forbidden"),
    [
        ("schemas", ("pipeline", "annotator", "training")),
        ("annotator", ("pipeline", "training")),
        ("pipeline.rules", ("pipeline.core", "pipeline.stages", "pipeline.tools", "pipeline.cli", "training")),
        ("pipeline.core", ("pipeline.stages", "pipeline.tools", "pipeline.cli", "pipeline.audit")),
        ("pipeline.stages", ("pipeline.tools", "pipeline.cli")),
        ("pipeline.audit", ("pipeline.stages", "pipeline.tools", "pipeline.cli")),
        ("pipeline.runtime", ("pipeline.stages", "pipeline.tools", "pipeline.cli")),
        ("pipeline.evaluation", ("pipeline.stages", "pipeline.tools", "pipeline.cli")),
        ("training", ("pipeline.stages", "pipeline.tools", "pipeline.cli", "pipeline.audit")),
    ],
)
def test_lower_layers_never_import_higher_ones(graph, layer, forbidden):
    offending = {
        module: sorted(i for i in imported if any(i == f or i.startswith(f + ".") for f in forbidden))
        for module, imported in _imports(graph, layer).items()
    }
    assert not {m: i for m, i in offending.items() if i}


def test_stage_modules_are_not_libraries(graph):
    users = {
        module: sorted(i for i in graph.direct(module) if i.startswith("pipeline.stages."))
        for module in graph.files
        if not module.startswith(("pipeline.stages", "pipeline.cli", "pipeline.tools"))
    }
    assert not {m: i for m, i in users.items() if i}


def _package(root: Path, files: dict[str, str]) -> ImportGraph:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return ImportGraph(root)


def test_closure_of_a_small_project(tmp_path):
    graph = _package(
        tmp_path,
        {
            "pipeline/__init__.py": '"""Docstring only: runs no code."""\n',
            "pipeline/a.py": "def f():\n    from pipeline.b import g\n    return g\n",
            "pipeline/b.py": "from . import c\nWORKER = 'worker.py'\ng = 1\n",
            "pipeline/c.py": "import schemas.vocab\n",
            "pipeline/worker.py": "print('run as a script')\n",
            "pipeline/unused.py": "X = 2\n",
            "schemas/__init__.py": "",
            "schemas/vocab.py": "X = 1\n",
        },
    )
    closure = graph.closure(["pipeline.a"])
    assert closure == {"pipeline/a.py", "pipeline/b.py", "pipeline/c.py", "pipeline/worker.py", "schemas/vocab.py"}
    assert graph.closure(["pipeline.a"], shallow={"pipeline.a"}) == {"pipeline/a.py"}
    deps = StageDeps("s", frozenset(closure), ("pipeline/a.py", "pipeline/b.py", "schemas", "training/x.py"))
    assert deps.missing == ["pipeline/c.py", "pipeline/worker.py"] and deps.unused == ["training/x.py"]
    assert compact(closure, graph) == [*sorted(closure - {"schemas/vocab.py"}), "schemas"]
