"""The code dependencies of every DVC stage, from the imports its command runs.

A stage's command is ``endocausal <subcommand> ...``; the code it runs is the CLI root
(``pipeline/cli/__init__.py``), the module that defines the subcommand and that module's
imports, the imports inside the subcommand's function (heavy modules are imported there), and
transitively every project module those import, package ``__init__`` files included (those holding
only a docstring run no code and are left out). The CLI
root's registration of the other command modules is left out: their code never runs for the
stage. A module that runs a sibling file as a script (``Path(__file__).with_name("x.py")``)
depends on that file too.

``check`` compares this closure with the project paths a stage lists under ``deps``;
``write`` replaces those paths in ``dvc.yaml`` with the closure, a package folder standing for
all of its modules when the stage imports every one of them.
"""

from __future__ import annotations

import ast
import inspect
import re
import shlex
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ruamel.yaml import YAML

PACKAGES = ("pipeline", "schemas", "annotator", "training")
CLI_ROOT = "pipeline/cli/__init__.py"
_SCRIPT = re.compile(r"^[A-Za-z_]\w*\.py$")


@dataclass(frozen=True)
class StageDeps:
    """One stage (a ``foreach`` group counts as one): the code it runs and the code its deps list."""

    stage: str
    closure: frozenset[str]  # project .py files, relative to the project root
    listed: tuple[str, ...]  # the project code paths (files or folders) in its deps

    @property
    def missing(self) -> list[str]:
        """Modules the stage runs that no dep covers: a change to them would not re-run it."""
        return sorted(f for f in self.closure if not any(_covers(d, f) for d in self.listed))

    @property
    def unused(self) -> list[str]:
        """Listed paths that cover no module the stage runs: a change to them re-runs it for nothing."""
        return sorted(d for d in self.listed if not any(_covers(d, f) for f in self.closure))


def _covers(dep: str, module: str) -> bool:
    return module == dep or module.startswith(dep.rstrip("/") + "/")


def _is_code(dep: str) -> bool:
    return isinstance(dep, str) and dep.split("/", 1)[0] in PACKAGES


class ImportGraph:
    """Project modules (dotted names) and the project modules each imports, found by parsing."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._trees: dict[str, ast.Module] = {}
        self.files: dict[str, str] = {}
        for package in PACKAGES:
            for path in sorted((root / package).rglob("*.py")):
                rel = path.relative_to(root).as_posix()
                parts = rel[:-3].split("/")
                self.files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = rel

    def _module_of(self, name: str) -> str | None:
        while name and name not in self.files:
            name = name.rpartition(".")[0]
        return name or None

    def _with_packages(self, module: str) -> Iterator[str]:
        parts = module.split(".")
        for i in range(1, len(parts) + 1):
            if ".".join(parts[:i]) in self.files:
                yield ".".join(parts[:i])

    def imports(self, nodes: Iterable[ast.AST], package: str) -> set[str]:
        """Project modules imported anywhere in ``nodes`` (relative imports resolved against ``package``)."""
        found: set[str] = set()
        for node in (n for top in nodes for n in ast.walk(top)):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                names = [f"{base}.{alias.name}" for alias in node.names] + [base]
            for name in names:
                if (module := self._module_of(name)) is not None:
                    found.update(self._with_packages(module))
        return found

    def _package(self, module: str) -> str:
        return module if self.files[module].endswith("/__init__.py") else module.rpartition(".")[0]

    def _tree(self, module: str) -> ast.Module:
        if module not in self._trees:
            path = self.root / self.files[module]
            self._trees[module] = ast.parse(path.read_text(), str(path))
        return self._trees[module]

    def module_level(self, module: str) -> frozenset[str]:
        """What importing ``module`` imports: its statements outside functions."""
        body = [n for n in self._tree(module).body if not isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
        return frozenset(self.imports(body, self._package(module)) - {module})

    def direct(self, module: str) -> frozenset[str]:
        """What ``module`` imports anywhere, functions included, plus the sibling scripts it names."""
        tree = self._tree(module)
        package = self._package(module)
        found = self.imports([tree], package)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and _SCRIPT.match(node.value):
                sibling = f"{package}.{node.value[:-3]}"
                if sibling in self.files:
                    found.add(sibling)
        return frozenset(found - {module})

    def closure(self, start: Iterable[str], shallow: Iterable[str] = ()) -> set[str]:
        """``start`` and every project module reachable from it, as file paths; of a ``shallow`` module
        only its module-level imports are followed (the CLI root's, none)."""
        shallow = set(shallow)
        seen: set[str] = set()
        todo = list(start)
        while todo:
            module = todo.pop()
            if module in seen:
                continue
            seen.add(module)
            if self.files[module] == CLI_ROOT:
                continue
            todo.extend(self.module_level(module) if module in shallow else self.direct(module))
        return {self.files[m] for m in seen if self.runs_code(m)}

    def runs_code(self, module: str) -> bool:
        """False for a package ``__init__`` holding nothing but its docstring."""
        body = self._tree(module).body
        docstring = body[:1] and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
        return len(body) > (1 if docstring else 0)


def _command(group: Any, words: list[str]) -> Any:
    """The (click) command that ``endocausal WORDS...`` runs (options and values skipped)."""
    ctx = type(group).context_class(group)
    command = group
    for word in words:
        if word.startswith("-") or not hasattr(command, "get_command"):
            break
        sub = command.get_command(ctx, word)
        if sub is None:
            break
        command = sub
    return command


def command_closure(graph: ImportGraph, cmd: str) -> set[str]:
    """The project files that ``cmd`` (``endocausal ...``) runs."""
    from typer.main import get_command

    from pipeline.cli import app

    words = shlex.split(cmd)
    if not words or words[0] != "endocausal":
        raise ValueError(f"{cmd!r}: a stage's command must be `endocausal <subcommand> ...`")
    callback = inspect.unwrap(_command(get_command(app), words[1:]).callback)
    module = callback.__module__
    function = ast.parse(inspect.getsource(callback))
    start = {"pipeline.cli", module, *graph.imports([function], module.rpartition(".")[0])}
    return graph.closure(start, shallow={module})


def _resolved_stages(root: Path) -> Mapping[str, list[tuple[str, list[Any]]]]:
    """Each stage of dvc.yaml (foreach groups by their base name) with the (cmd, deps) of its instances."""
    from dvc.repo import Repo

    stages: dict[str, list[tuple[str, list[Any]]]] = {}
    with Repo(str(root)) as repo:
        for stage in repo.index.stages:
            name = stage.name.split("@", 1)[0]
            deps = [Path(d.def_path).as_posix() for d in stage.deps if not d.def_path.startswith(("http", "s3:"))]
            stages.setdefault(name, []).append((stage.cmd, deps))
    return stages


def stage_deps(root: Path, graph: ImportGraph | None = None) -> list[StageDeps]:
    """The code closure and listed code deps of every stage in ``root/dvc.yaml``."""
    graph = graph or ImportGraph(root)
    result = []
    for name, instances in _resolved_stages(root).items():
        closure: set[str] = set()
        listed: set[str] = set()
        for cmd, deps in instances:
            closure |= command_closure(graph, cmd)
            listed |= {d for d in deps if _is_code(d)}
        result.append(StageDeps(name, frozenset(closure), tuple(sorted(listed))))
    return result


def compact(files: Iterable[str], graph: ImportGraph) -> list[str]:
    """``files`` with every package folder whose modules (that run code) are all present given as the folder."""
    files = set(files)
    root = graph.root
    runs_code = {path for module, path in graph.files.items() if graph.runs_code(module)}
    folders = sorted({str(Path(f).parent.as_posix()) for f in files}, key=lambda d: d.count("/"))
    covered: list[str] = []
    for folder in folders:
        if any(_covers(c, folder) for c in covered):
            continue
        modules = {p.relative_to(root).as_posix() for p in (root / folder).rglob("*.py")} & runs_code
        if modules <= files:
            covered.append(folder)
    return sorted(covered + [f for f in files if not any(_covers(c, f) for c in covered)])


def write(root: Path) -> list[str]:
    """Rewrite the code deps of every stage in ``root/dvc.yaml`` to its closure; returns the stages changed."""
    yaml = YAML()
    yaml.preserve_quotes = True
    yaml.width = 4096
    yaml.indent(mapping=2, sequence=4, offset=2)
    path = root / "dvc.yaml"
    document = yaml.load(path.read_text())
    changed = []
    graph = ImportGraph(root)
    for deps in stage_deps(root, graph):
        body = document["stages"][deps.stage]
        body = body.get("do", body)
        wanted = compact(deps.closure, graph)
        kept = [d for d in body.get("deps", []) if not _is_code(d)]
        if [d for d in body.get("deps", []) if _is_code(d)] != wanted:
            body["deps"] = kept + wanted
            changed.append(deps.stage)
    with path.open("w") as handle:
        yaml.dump(document, handle)
    return changed
