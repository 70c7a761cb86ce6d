"""The annotators' path end to end: `endocausal review serve`, a review in headless Chromium,
`endocausal review pull`, and the import marking the edited region `edited`.

Needs the Label Studio environment (``make labelstudio-env``) and Debian's chromium
(``make chromium``), which Playwright drives through ``executable_path`` (it never downloads
a browser). ``ENDOCAUSAL_REVIEW_SCREENSHOT=docs/label-studio-review.png`` also writes the
task page's screenshot there (the README's).
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from test_labelstudio import HEIGHT, RECORDING, WIDTH, frame_proposals, image_url, recording_metadata

from annotator.labelstudio import labelstudio_tasks, read_labelstudio_export, result_id
from annotator.labelstudio_server import DEFAULT_PASSWORD, DEFAULT_TOKEN, DEFAULT_USERNAME, free_port, healthy
from annotator.matching import review_annotations
from pipeline.config import ReviewParams
from schemas.records import Proposal
from schemas.vocab import InstanceClass

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
LS_VENV = ROOT / ".venv-labelstudio"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
READY_TIMEOUT_S = 660  # past start_server's own STARTUP_TIMEOUT_S, so its error is the one seen
PAGE_TIMEOUT_MS = 90_000
FRAMES = (0, 3)
BACKGROUND_BGR = (60, 40, 120)
LUMEN_BGR = (30, 20, 60)
DRAG_PX = (40, 20)  # screen pixels the polyp is dragged by (about 6 x 3 frame pixels)


def write_review_tasks(folder: Path, proposals: list[Proposal]) -> list[dict[str, Any]]:
    """export_review's Label Studio layout: tasks.json and frames/<recording>/<frame>.png."""
    tasks = labelstudio_tasks(proposals, {RECORDING: recording_metadata()}, image_url)
    (folder / "frames" / RECORDING).mkdir(parents=True)
    (folder / "tasks.json").write_text(json.dumps(tasks, indent=1))
    frame = np.full((HEIGHT, WIDTH, 3), BACKGROUND_BGR, np.uint8)
    cv2.circle(frame, (48, 36), 25, LUMEN_BGR, -1)
    for index in FRAMES:
        cv2.imwrite(str(folder / "frames" / RECORDING / f"{index:06d}.png"), frame)
    return tasks


@dataclass
class Serve:
    """A running `endocausal review serve` and the lines it printed."""

    process: subprocess.Popen
    lines: queue.Queue  # its stdout lines, then None at the end
    printed: list[str]
    ended: bool = False

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while not self.ended and time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=1)
            except queue.Empty:
                if self.process.poll() is not None and self.lines.empty():
                    break
                continue
            if line is None:
                self.ended = True
                break
            self.printed.append(line)
            if match := re.search(pattern, line):
                return match
        pytest.fail(f"review serve never printed {pattern!r}; it printed:\n" + "".join(self.printed)[-4000:])

    @classmethod
    def start(cls, command: list[str]) -> Serve:
        env = {k: v for k, v in os.environ.items() if not k.startswith("ENDOCAUSAL_LS_")} | {"PYTHONUNBUFFERED": "1"}
        process = subprocess.Popen(
            command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        lines: queue.Queue = queue.Queue()

        def read() -> None:
            for line in process.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()
        return cls(process, lines, [])

    def stop(self) -> int:
        """Ctrl-C, as a terminal sends it; the rest of its output is kept."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            status = self.process.wait(timeout=90)
        except subprocess.TimeoutExpired:
            self.process.kill()
            status = self.process.wait()
        while not self.ended:
            line = self.lines.get()
            self.ended = line is None
            self.printed += [] if line is None else [line]
        return status


def endocausal(*args: str) -> list[str]:
    """The ``endocausal`` command of the code under test (this checkout)."""
    return [sys.executable, "-c", "from pipeline.cli import app; app()", *args]


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[tuple[Serve, int, list[dict[str, Any]]]]:
    for path, make in ((LS_VENV / "bin" / "label-studio", "labelstudio-env"), (CHROMIUM, "chromium")):
        if not path.exists():
            pytest.fail(f"{path} is missing: run `make {make}`")
    tasks = write_review_tasks(tmp_path / "labelstudio", [p for p in frame_proposals() if p.frame_index in FRAMES])
    port = free_port()
    command = endocausal("review", "serve", "--tasks", str(tmp_path / "labelstudio"), "--port", str(port))
    command += ["--data-dir", str(tmp_path / ".labelstudio"), "--venv", str(LS_VENV)]
    running = Serve.start(command)
    try:
        yield running, port, tasks
    finally:
        running.stop()


def api(url: str, path: str) -> Any:
    request = urllib.request.Request(f"{url}{path}", headers={"Authorization": f"Token {DEFAULT_TOKEN}"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.load(response)


def wait_submitted(url: str, task: int, timeout: float = 60) -> None:
    """Until the task has an annotation (the page's Submit has reached the server)."""
    deadline = time.monotonic() + timeout
    while not api(url, f"/api/tasks/{task}/annotations"):
        if time.monotonic() > deadline:
            pytest.fail(f"task {task}: no annotation {timeout:.0f} s after Submit")
        time.sleep(0.5)


def screen_point(box: dict[str, float], percent: np.ndarray) -> tuple[float, float]:
    """Where a point in percent of the image lies on the page (the image fills the stage)."""
    return box["x"] + percent[0] / 100 * box["width"], box["y"] + percent[1] / 100 * box["height"]


def test_review_serve_browser_pull_import(serve: tuple[Serve, int, list[dict[str, Any]]], tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    server, port, tasks = serve
    command = server.process.args
    start = time.monotonic()
    ready = server.wait_for(r"Label Studio: (http://127\.0\.0\.1:\d+)/projects/(\d+)/data", READY_TIMEOUT_S)
    url, project = ready.group(1), int(ready.group(2))
    print(f"review serve printed its URL after {time.monotonic() - start:.0f} s")
    assert url == f"http://127.0.0.1:{port}"
    login = server.wait_for(r"login: (\S+) / (\S+) \(API token (\S+)\)", 10)
    assert login.groups() == (DEFAULT_USERNAME, DEFAULT_PASSWORD, DEFAULT_TOKEN)
    assert "2 task(s) imported" in "".join(server.printed)

    listed = api(url, f"/api/tasks?project={project}")
    task_of = {t["data"]["frame_index"]: t["id"] for t in (listed["tasks"] if isinstance(listed, dict) else listed)}
    assert sorted(task_of) == list(FRAMES)
    offered = {r["value"]["polygonlabels"][0]: r for r in tasks[0]["predictions"][0]["result"]}
    frame = cv2.imread(str(tmp_path / "labelstudio" / "frames" / RECORDING / "000000.png"))

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        page.goto(f"{url}/user/login/")
        page.fill("input[name=email]", DEFAULT_USERNAME)
        page.fill("input[name=password]", DEFAULT_PASSWORD)
        page.click("button[type=submit]")
        page.wait_for_load_state("networkidle")

        # The proposals of frame 0, prelabelled from the predictions: listed and drawn on the frame.
        page.goto(f"{url}/projects/{project}/data?task={task_of[0]}")
        regions = page.locator(".lsf-tree__node_type_polygonregion")
        regions.nth(len(offered) - 1).wait_for()
        page.wait_for_load_state("networkidle")
        listed_labels = [text.split("\n")[1] for text in regions.all_inner_texts()]
        assert sorted(listed_labels) == sorted(offered)
        box = page.locator(".konvajs-content").first.bounding_box()
        assert box is not None and box["width"] / box["height"] == pytest.approx(WIDTH / HEIGHT, rel=0.02)
        png = page.screenshot()
        shot = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)

        def colour(percent: np.ndarray) -> np.ndarray:
            x, y = screen_point(box, percent)
            return shot[int(y), int(x)].astype(int)

        corner = np.array([2.0, 2.0])  # no region there: the frame itself, served as a local file
        assert np.abs(colour(corner) - BACKGROUND_BGR).max() <= 8
        for label, result in offered.items():
            centre = np.array(result["value"]["points"]).mean(axis=0)
            below = frame[int(centre[1] * HEIGHT / 100), int(centre[0] * WIDTH / 100)].astype(int)
            assert np.abs(colour(centre) - below).max() > 12, f"no {label} region drawn at its centre"
        (tmp_path / "task.png").write_bytes(png)
        if target := os.environ.get("ENDOCAUSAL_REVIEW_SCREENSHOT"):
            shutil.copyfile(tmp_path / "task.png", target)

        # Edit: drag the polyp, submit; frame 3 is accepted as proposed.
        x, y = screen_point(box, np.array(offered["polyp"]["value"]["points"]).mean(axis=0))
        page.mouse.click(x, y)
        page.wait_for_timeout(500)
        page.mouse.move(x, y)
        page.mouse.down()
        for step in range(1, 11):
            page.mouse.move(x + DRAG_PX[0] * step / 10, y + DRAG_PX[1] * step / 10)
        page.mouse.up()
        page.get_by_role("button", name="Submit").click()
        wait_submitted(url, task_of[0])
        page.goto(f"{url}/projects/{project}/data?task={task_of[3]}")
        page.locator(".lsf-tree__node_type_polygonregion").nth(1).wait_for()
        page.get_by_role("button", name="Submit").click()
        wait_submitted(url, task_of[3])
        browser.close()

    out = tmp_path / "reviewed" / "label-studio.json"
    pull = endocausal("review", "pull", "--url", url, "--out", str(out), "--venv", str(LS_VENV))
    first = subprocess.run(pull, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    assert f"2 task(s), 2 submitted -> {out} (written)" in first.stdout
    stamp = out.stat().st_mtime_ns
    second = subprocess.run(pull, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert "(unchanged)" in second.stdout and out.stat().st_mtime_ns == stamp

    proposals = [p for p in frame_proposals() if p.frame_index in FRAMES]
    imported = read_labelstudio_export(out, {RECORDING: recording_metadata()})
    assert imported.problems == []
    matched = review_annotations(imported.instances, proposals, ReviewParams(), {RECORDING: (HEIGHT, WIDTH)})
    status = {(a.frame_index, a.instance_class): a.review_status.value for a in matched}
    polyp = next(p for p in proposals if p.frame_index == 0 and p.instance_class is InstanceClass.POLYP)
    edited = next(a for a in matched if a.proposal_id == polyp.proposal_id)
    assert edited.review_status.value == "edited" and edited.iou_to_proposal < ReviewParams().accept_iou
    assert result_id(polyp.proposal_id) in out.read_text()
    assert [s for key, s in status.items() if key != (0, InstanceClass.POLYP)] == ["accepted"] * (len(status) - 1)

    stop = time.monotonic()
    assert server.stop() == 0
    assert "review serve: stopped" in "".join(server.printed)
    assert not healthy(url), "Label Studio still answers after Ctrl-C"
    print(f"review serve stopped {time.monotonic() - stop:.1f} s after Ctrl-C")

    # Served again on the same data: the project is reused and no task imported twice.
    again = Serve.start(command)
    try:
        again.wait_for(r"reused: 0 task\(s\) imported, 2 already there", READY_TIMEOUT_S)
        again.wait_for(r"Label Studio: " + re.escape(f"{url}/projects/{project}/data"), 10)
    finally:
        assert again.stop() == 0
