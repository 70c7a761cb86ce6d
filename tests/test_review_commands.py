"""`endocausal review serve` / `review pull` without a server: their checks, errors and the
unchanged-export skip (the server itself: tests/test_review_serve.py, slow)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

from annotator.labelstudio_driver import new_tasks
from annotator.labelstudio_server import (
    DEFAULT_PASSWORD,
    DEFAULT_TOKEN,
    DEFAULT_USERNAME,
    Login,
    export_summary,
    free_port,
    normalized_export,
    server_env,
    write_if_changed,
)
from pipeline.cli import app

runner = CliRunner()


def fake_venv(root: Path) -> Path:
    """A Label Studio environment whose executables exist (never run by these tests)."""
    venv = root / "venv"
    (venv / "bin").mkdir(parents=True)
    for name in ("python", "label-studio"):
        path = venv / "bin" / name
        path.write_text("#!/bin/sh\nexit 99\n")
        path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return venv


def task(recording: str, frame: int) -> dict:
    return {"data": {"recording_id": recording, "frame_index": frame, "image": f"/{recording}/{frame}"}}


def test_write_if_changed_skips_identical_bytes(tmp_path: Path) -> None:
    out = tmp_path / "reviewed" / "label-studio.json"
    assert write_if_changed(out, b"[1]\n")
    os.utime(out, ns=(1, 1))
    assert not write_if_changed(out, b"[1]\n")
    assert out.stat().st_mtime_ns == 1  # untouched: DVC sees no change
    assert write_if_changed(out, b"[2]\n") and out.read_bytes() == b"[2]\n"
    assert sorted(p.name for p in out.parent.iterdir()) == ["label-studio.json"]  # no temporary left


def test_normalized_export_is_stable() -> None:
    a = [
        {"id": 2, "annotations": [], "data": {"b": 1, "a": 2}},
        {"id": 1, "predictions": [{"created_ago": "1 minute", "score": 0.5}]},
    ]
    b = [
        {"predictions": [{"score": 0.5, "created_ago": "7 minutes"}], "id": 1},
        {"data": {"a": 2, "b": 1}, "annotations": [], "id": 2},
    ]
    first = normalized_export(json.dumps(a).encode())
    assert first == normalized_export(json.dumps(b, indent=4).encode())
    assert [t["id"] for t in json.loads(first)] == [1, 2] and b"created_ago" not in first


def test_export_summary_counts_submitted_tasks() -> None:
    export = [
        {"id": 1, "annotations": [{"result": []}]},
        {"id": 2, "annotations": [{"was_cancelled": True}]},
        {"id": 3, "annotations": []},
    ]
    assert export_summary(json.dumps(export).encode()) == (3, 1)


def test_new_tasks_skips_frames_already_in_the_project() -> None:
    tasks = [task("rec-a", 0), task("rec-a", 20), task("rec-b", 0)]
    existing = [task("rec-a", 20)["data"], {"image": "a task of someone else"}]
    assert new_tasks(tasks, existing) == [tasks[0], tasks[2]]
    assert new_tasks(tasks, [t["data"] for t in tasks]) == []


def test_login_options_then_environment_then_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("ENDOCAUSAL_LS_USERNAME", "ENDOCAUSAL_LS_PASSWORD", "ENDOCAUSAL_LS_TOKEN"):
        monkeypatch.delenv(name, raising=False)
    assert Login.from_env() == Login(DEFAULT_USERNAME, DEFAULT_PASSWORD, DEFAULT_TOKEN)
    monkeypatch.setenv("ENDOCAUSAL_LS_PASSWORD", "from-env")
    monkeypatch.setenv("ENDOCAUSAL_LS_TOKEN", "envtoken")
    assert Login.from_env(token="option") == Login(DEFAULT_USERNAME, "from-env", "option")


def test_server_env_serves_local_files_and_drops_pythonpath(tmp_path: Path) -> None:
    env = server_env(tmp_path / "ls", tmp_path / "tasks", {"PYTHONPATH": "/x", "HOME": "/h"})
    assert env["LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED"] == "true"
    assert env["LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT"] == str((tmp_path / "tasks").resolve())
    assert env["LABEL_STUDIO_BASE_DATA_DIR"] == str((tmp_path / "ls").resolve())
    assert "PYTHONPATH" not in env and env["HOME"] == "/h"


def test_serve_names_the_missing_tasks_file(tmp_path: Path) -> None:
    result = runner.invoke(app, ["review", "serve", "--tasks", str(tmp_path / "nope"), "--venv", str(tmp_path)])
    assert result.exit_code == 1
    assert f"{tmp_path / 'nope' / 'tasks.json'} is missing: run `dvc repro export_review`" in result.output


def test_serve_and_pull_name_the_missing_environment(tmp_path: Path) -> None:
    tasks = tmp_path / "labelstudio"
    (tasks / "frames").mkdir(parents=True)
    (tasks / "tasks.json").write_text("[]")
    venv = tmp_path / "no-venv"
    serve = runner.invoke(app, ["review", "serve", "--tasks", str(tasks), "--venv", str(venv)])
    assert serve.exit_code == 1
    assert f"{venv / 'bin' / 'label-studio'} is missing: build the Label Studio environment with" in serve.output
    assert "make labelstudio-env" in serve.output
    pull = runner.invoke(app, ["review", "pull", "--venv", str(venv), "--out", str(tmp_path / "x.json")])
    assert pull.exit_code == 1 and f"{venv / 'bin' / 'python'} is missing" in pull.output


def test_pull_names_the_url_when_no_server_runs(tmp_path: Path) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    out = tmp_path / "x.json"
    result = runner.invoke(app, ["review", "pull", "--url", url, "--venv", str(fake_venv(tmp_path)), "--out", str(out)])
    assert result.exit_code == 1
    assert f"no Label Studio answers at {url}/health: start it with `endocausal review serve`" in result.output
    assert not out.exists()


def test_pull_refuses_a_review_dir_of_another_format(tmp_path: Path) -> None:
    params = Path(__file__).resolve().parents[1] / "params.yaml"  # the demo reviews in CVAT
    result = runner.invoke(app, ["review", "pull", "--params", str(params), "--venv", str(fake_venv(tmp_path))])
    assert result.exit_code == 1
    assert f"{params}: review.format is 'cvat'" in result.output and "or pass --out" in result.output


def test_serve_refuses_a_port_in_use(tmp_path: Path) -> None:
    import socket

    tasks = tmp_path / "labelstudio"
    (tasks / "frames").mkdir(parents=True)
    (tasks / "tasks.json").write_text("[]")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        args = ["review", "serve", "--tasks", str(tasks), "--venv", str(fake_venv(tmp_path)), "--port", str(port)]
        result = runner.invoke(app, [*args, "--data-dir", str(tmp_path / "ls")])
    assert result.exit_code == 1 and f"127.0.0.1:{port} is already in use" in result.output
