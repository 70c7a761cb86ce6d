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
STAGES = tuple(yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"])
UP_TO_HULLS = {"sample", "ingest", "propose", "export_review", "review_import", "hulls"}


def _run(args: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _ran(output: str) -> set[str]:
    return {stage for stage in STAGES if f"Running stage '{stage}'" in output}


def _set_params(project: Path, **sections: dict) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    for name, values in sections.items():
        params[name].update(values)
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """The project's files (tracked and new, not ignored) in a fresh git repository."""
    dest = tmp_path_factory.mktemp("project")
    listing = ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"]
    files = subprocess.run(listing, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file() and not name.startswith("data/") and name != "dvc.lock":
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    _set_params(dest, sample={"recordings": 2, "width": 96, "height": 80})
    for args in (
        ["git", "init", "-q"],
        ["git", "add", "-A"],
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "copy"],
    ):
        _run(args, dest)
    return dest


@pytest.mark.slow
def test_dvc_repro_builds_everything_and_reruns_only_what_changed(project):
    assert _ran(_run(["dvc", "repro"], project)) == set(STAGES)
    manifest = pq.read_table(project / "data/ingest/manifest.parquet")
    assert manifest.num_rows == 2 * 3
    assert set(manifest.column("kind").to_pylist()) == {"video", "commands", "metadata"}
    assert pq.read_table(project / "data/proposals/proposals.parquet").num_rows > 0
    decisions = pq.read_table(project / "data/labels/decisions.parquet")
    assert decisions.num_rows > 0 and set(decisions.column("episode_id").to_pylist()) == {
        f"sim-{i:03d}-{organ}-original" for i, organ in ((0, "esophagus"), (1, "colon"))
    }
    assert pq.read_table(project / "data/labels/episodes.parquet").num_rows == 2
    statuses = set(pq.read_table(project / "data/review/instances.parquet").column("review_status").to_pylist())
    assert statuses <= {"accepted", "edited", "added", "deleted"} and statuses
    dag = _run(["dvc", "dag"], project)
    assert all(stage in dag for stage in STAGES)

    again = _run(["dvc", "repro"], project)
    assert "didn't change, skipping" in again and not _ran(again)

    # The lab's way: the annotators' exports live in their own folder; a new export
    # re-runs exactly the review import (and the assembly, which records every param).
    reviewed = project / "data/reviewed/cvat"
    shutil.copytree(project / "data/annotations/cvat", reviewed)
    _set_params(project, review={"dir": "data/reviewed/cvat"})
    assert _ran(_run(["dvc", "repro"], project)) - {"assemble"} == {"review_import"}
    xml = sorted(reviewed.glob("*.xml"))[0]
    xml.write_text(xml.read_text().replace('label="lumen"', 'label="tumour"', 1))
    _set_params(project, review={"lenient": True})
    rerun = _ran(_run(["dvc", "repro"], project))
    assert "review_import" in rerun and not rerun & (UP_TO_HULLS - {"review_import", "hulls"})
    assert "unknown label 'tumour'" in (project / "data/review/report.md").read_text()

    experiment = _run(["dvc", "exp", "run", "-S", "labels.tau_a=30"], project)
    rerun = _ran(experiment)
    assert "labels" in rerun and not rerun & UP_TO_HULLS, "a labelling parameter re-runs only labelling and after"

    _set_params(project, sample={"width": 112})
    assert _ran(_run(["dvc", "repro"], project)) == set(STAGES)
    widths = pq.read_table(project / "data/ingest/recordings.parquet").column("width").to_pylist()
    assert widths == [112, 112]
