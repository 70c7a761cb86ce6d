"""A real Label Studio server on loopback: our tasks in, a review through the API, the export back.

Label Studio and its SDK live in their own environment (``make labelstudio-env``); the
server is started by ``annotator.labelstudio_server`` (as ``endocausal review serve`` does)
and driven by a small SDK script run with that environment's Python, exchanging JSON files
with this test.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_labelstudio import (
    HEIGHT,
    RECORDING,
    WIDTH,
    frame_proposals,
    image_url,
    recording_metadata,
)

from annotator.labelstudio import (
    LABEL_CONFIG,
    NEEDS_REVIEW,
    NEEDS_REVIEW_CHOICE,
    OPENING_SHAPE,
    labelstudio_tasks,
    polygon_result,
    read_labelstudio_export,
    result_id,
)
from annotator.labelstudio_server import LabelStudioError, Login, free_port, start_server
from schemas.vocab import InstanceClass

pytestmark = pytest.mark.slow

LS_VENV = Path(__file__).resolve().parents[1] / ".venv-labelstudio"
USER, PASSWORD, TOKEN = "reviewer@example.org", "endocausal-ls-pass", "endocausal0token0for0tests"

DRIVER = """
import json, sys
from label_studio_sdk import LabelStudio

request = json.load(open(sys.argv[1]))
ls = LabelStudio(base_url=request["url"], api_key=request["token"])
if request["step"] == "setup":
    project = ls.projects.create(title="EndoCausal review", label_config=request["label_config"])
    ls.projects.import_tasks(id=project.id, request=request["tasks"])
    me = ls.users.whoami()
    tasks = [{"id": t.id, "data": t.data,
              "predictions": [{"model_version": p.model_version, "score": p.score, "result": p.result}
                              for p in ls.predictions.list(task=t.id)]}
             for t in ls.tasks.list(project=project.id)]
    response = {"project": project.id, "user": {"id": me.id, "email": me.email}, "tasks": tasks}
else:
    for review in request["reviews"]:
        ls.annotations.create(id=review["task"], result=review["result"], was_cancelled=False, lead_time=12.5)
    export = b"".join(ls.projects.exports.download_sync(id=request["project"], export_type="JSON",
                                                        download_all_tasks=True))
    open(request["export"], "wb").write(export)
    response = {"export_bytes": len(export)}
json.dump(response, open(sys.argv[2], "w"))
"""


@dataclass(frozen=True)
class Server:
    url: str
    startup_s: float
    workdir: Path

    def drive(self, step: str, **request: Any) -> dict[str, Any]:
        """Run one DRIVER step with the Label Studio environment's Python."""
        script = self.workdir / "driver.py"
        script.write_text(DRIVER)
        request_path, response_path = self.workdir / f"{step}-in.json", self.workdir / f"{step}-out.json"
        request_path.write_text(json.dumps(request | {"step": step, "url": self.url, "token": TOKEN}))
        run = subprocess.run(
            [str(LS_VENV / "bin" / "python"), "-I", str(script), str(request_path), str(response_path)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 0, run.stderr[-4000:]
        return json.loads(response_path.read_text())


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    """A fresh Label Studio on loopback with its data in ``tmp_path``; always stopped."""
    start = time.monotonic()
    try:
        running = start_server(LS_VENV, tmp_path / "ls-data", tmp_path, free_port(), Login(USER, PASSWORD, TOKEN))
    except LabelStudioError as error:
        pytest.fail(str(error))
    try:
        yield Server(running.url, time.monotonic() - start, tmp_path)
    finally:
        running.stop()


def test_review_round_trip_through_label_studio(server: Server, tmp_path: Path) -> None:
    print(f"Label Studio answered /health after {server.startup_s:.1f} s")
    metadata = {RECORDING: recording_metadata()}
    proposals = [p for p in frame_proposals() if p.frame_index in (0, 3)]
    polyp, ulcer, stenosis = (p for p in proposals if p.frame_index == 0)
    tasks = labelstudio_tasks(proposals, metadata, image_url)
    setup = server.drive("setup", label_config=LABEL_CONFIG, tasks=tasks)
    stored = sorted(setup["tasks"], key=lambda t: t["data"]["frame_index"])
    assert [t["data"] for t in stored] == [t["data"] for t in tasks]
    assert [t["predictions"] for t in stored] == [t["predictions"] for t in tasks]

    added = np.array([[60.0, 40.0], [90.0, 42.0], [88.0, 70.0], [62.0, 68.0]])
    shift_px = 3.0

    def review(task: dict[str, Any]) -> list[dict[str, Any]]:
        results = [r for p in task["predictions"] for r in p["result"]]
        if task["data"]["frame_index"] != 0:
            return results  # all accepted unchanged
        by_id = {r["id"]: r for r in results}
        edited = json.loads(json.dumps(by_id[result_id(stenosis.proposal_id)]))
        edited["value"]["points"] = [[x + shift_px * 100 / WIDTH, y] for x, y in edited["value"]["points"]]
        return [
            by_id[result_id(polyp.proposal_id)],  # accepted unchanged; the ulcer is dropped
            edited,
            {
                "id": edited["id"],
                "type": "choices",
                "from_name": OPENING_SHAPE,
                "to_name": "image",
                "value": {"choices": ["crescent"]},
            },
            {
                "id": result_id(polyp.proposal_id),
                "type": "choices",
                "from_name": NEEDS_REVIEW,
                "to_name": "image",
                "value": {"choices": [NEEDS_REVIEW_CHOICE]},
            },
            polygon_result("added0001", InstanceClass.LUMEN, added, WIDTH, HEIGHT),
        ]

    before = datetime.now(UTC)
    export = tmp_path / "export.json"
    server.drive(
        "review",
        project=setup["project"],
        export=str(export),
        reviews=[{"task": t["id"], "result": review(t)} for t in stored],
    )
    after = datetime.now(UTC)

    result = read_labelstudio_export(export, metadata)
    assert result.problems == []
    instances = {(i.frame_index, i.proposal_id): i for i in result.instances}
    assert len(instances) == len(result.instances) == 5
    frame3 = {p.proposal_id for p in proposals if p.frame_index == 3}
    assert {pid for f, pid in instances if f == 3} == frame3
    assert {pid for f, pid in instances if f == 0} == {polyp.proposal_id, stenosis.proposal_id, None}
    assert ulcer.proposal_id not in {i.proposal_id for i in result.instances}

    offered = {r["id"]: r for r in tasks[0]["predictions"][0]["result"]}
    accepted = instances[(0, polyp.proposal_id)]
    np.testing.assert_allclose(
        accepted.polygon, np.array(offered[result_id(polyp.proposal_id)]["value"]["points"]) * [WIDTH, HEIGHT] / 100
    )
    assert accepted.needs_review and accepted.instance_class is InstanceClass.POLYP

    edited = instances[(0, stenosis.proposal_id)]
    proposed = np.array(offered[result_id(stenosis.proposal_id)]["value"]["points"]) * [WIDTH, HEIGHT] / 100
    np.testing.assert_allclose(edited.polygon, proposed + [shift_px, 0.0])
    assert edited.opening_shape == "crescent" and not edited.needs_review

    new = instances[(0, None)]
    assert new.instance_class is InstanceClass.LUMEN
    np.testing.assert_allclose(new.polygon, added)

    for instance in result.instances:
        assert instance.reviewer == str(setup["user"]["id"])
        assert instance.review_time is not None and before <= instance.review_time <= after
    assert setup["user"]["email"] == USER
