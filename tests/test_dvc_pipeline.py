"""End to end: the DVC DAG on a tiny sample, in a copy of the working tree (slow)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(args: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """The project's files (tracked and new, not ignored) in a fresh git repository."""
    dest = tmp_path_factory.mktemp("project")
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file() and not name.startswith("data/"):
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    params = yaml.safe_load((dest / "params.yaml").read_text())
    params["sample"].update(recordings=2, width=96, height=80)
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for args in (
        ["git", "init", "-q"],
        ["git", "add", "-A"],
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "copy"],
    ):
        _run(args, dest)
    return dest


@pytest.mark.slow
def test_dvc_repro_builds_the_manifest_and_reruns_only_what_changed(project):
    _run(["dvc", "repro"], project)
    manifest = pq.read_table(project / "data/ingest/manifest.parquet")
    assert manifest.num_rows == 2 * 3
    assert set(manifest.column("kind").to_pylist()) == {"video", "commands", "metadata"}
    assert "sample" in _run(["dvc", "dag"], project) and "ingest" in _run(["dvc", "dag"], project)

    again = _run(["dvc", "repro"], project)
    assert "didn't change, skipping" in again and "Running stage" not in again

    params = yaml.safe_load((project / "params.yaml").read_text())
    params["sample"]["width"] = 112
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    changed = _run(["dvc", "repro"], project)
    assert "Running stage 'sample'" in changed and "Running stage 'ingest'" in changed
    widths = pq.read_table(project / "data/ingest/recordings.parquet").column("width").to_pylist()
    assert widths == [112, 112]
