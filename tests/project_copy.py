"""A copy of the project (tracked and new files, not ignored, no data) in a fresh git
repository, with a tiny sample: where the tests run the real DVC DAG."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(args: list[str], cwd: Path) -> str:
    """Run a command with this environment's tools first on PATH; its stdout, or fail."""
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def set_params(project: Path, **sections: dict) -> None:
    params = yaml.safe_load((project / "params.yaml").read_text())
    for name, values in sections.items():
        params[name].update(values)
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def _smoke_training(project: Path) -> None:
    """Training in a project copy is a smoke run: one epoch for f_psi and for each stage, whichever the recipe."""
    train = yaml.safe_load((project / "params.yaml").read_text())["train"]
    train["pointmap"]["pretrain"]["epochs"] = 1
    for recipe in train["recipes"].values():
        recipe["stage1_epochs"] = 1
    set_params(project, train=train)


def copy_project(dest: Path) -> Path:
    """The project's files in ``dest`` as a new git repository, sampling 2 recordings at 96 x 80
    (tau_a scaled with the width)."""
    listing = ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"]
    files = subprocess.run(listing, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file() and not name.startswith("data/") and name != "dvc.lock":
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    set_params(dest, sample={"recordings": 2, "width": 96, "height": 80})
    set_params(dest, labels={"tau_a": 12})  # tau_a is in pixels of the image: 40 at 320 px wide
    set_params(dest, evaluate={"split": "train"})  # both recordings of the copy are in train
    _smoke_training(dest)
    for args in (
        ["git", "init", "-q"],
        ["git", "add", "-A"],
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "copy"],
    ):
        run(args, dest)
    return dest
