"""The Label Studio SDK side of ``endocausal review serve`` and ``review pull``.

Runs with the Python of ``.venv-labelstudio`` (``make labelstudio-env``), whose pins clash
with the project's, as ``python -I labelstudio_driver.py REQUEST.json RESPONSE.json``: it
reads one request, does one step against a running server and writes one JSON response.
A failure the user can act on (unknown project, rejected token, server gone) is answered
as ``{"error": "..."}`` with exit status 2; anything else is a traceback on stderr.

Only the standard library is imported at module level, so the project's own environment
can import and test the pure parts (``new_tasks``).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable
from typing import Any

TaskKey = tuple[str, int]


def task_key(data: dict[str, Any]) -> TaskKey:
    """A review task's identity: its recording and frame."""
    return str(data["recording_id"]), int(data["frame_index"])


def new_tasks(tasks: list[dict[str, Any]], existing: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The tasks whose (recording, frame) is not among the ``existing`` task data, in order."""
    seen = {task_key(data) for data in existing if "recording_id" in data and "frame_index" in data}
    return [t for t in tasks if task_key(t["data"]) not in seen]


class Refused(Exception):
    """A failure reported to the caller as {"error": message}."""


def _project(ls: Any, title: str) -> Any | None:
    matches = [p for p in ls.projects.list(title=title) if p.title == title]
    return min(matches, key=lambda p: p.id) if matches else None


def _tasks(ls: Any, project: int) -> list[dict[str, Any]]:
    return [{"id": t.id, "data": t.data} for t in ls.tasks.list(project=project)]


def setup(ls: Any, request: dict[str, Any]) -> dict[str, Any]:
    """Create the project (or reuse the one with this title), give it the local storage that
    lets Label Studio serve the frames, and import the tasks it does not have yet."""
    project = _project(ls, request["title"])
    created = project is None
    if created:
        project = ls.projects.create(title=request["title"], label_config=request["label_config"])
    frames = os.path.normpath(request["frames_dir"])
    if not any(os.path.normpath(s.path or "") == frames for s in ls.import_storage.local.list(project=project.id)):
        ls.import_storage.local.create(project=project.id, path=frames, title="review frames", use_blob_urls=False)
    existing = _tasks(ls, project.id)
    todo = new_tasks(request["tasks"], (t["data"] for t in existing))
    if todo:
        ls.projects.import_tasks(id=project.id, request=todo)
    return {"project": project.id, "created": created, "imported": len(todo), "kept": len(existing)}


def pull(ls: Any, request: dict[str, Any]) -> dict[str, Any]:
    """Download the project's JSON export of every task into ``request["export"]``."""
    project = _project(ls, request["title"])
    if project is None:
        titles = ", ".join(repr(p.title) for p in ls.projects.list()) or "none"
        raise Refused(
            f"{request['url']}: no project titled {request['title']!r} (projects there: {titles}); "
            "`endocausal review serve` creates it"
        )
    export = b"".join(ls.projects.exports.download_sync(id=project.id, export_type="JSON", download_all_tasks=True))
    with open(request["export"], "wb") as handle:
        handle.write(export)
    return {"project": project.id, "bytes": len(export)}


STEPS = {"setup": setup, "pull": pull}


def main(request_path: str, response_path: str) -> int:
    with open(request_path) as handle:
        request = json.load(handle)
    from label_studio_sdk import LabelStudio
    from label_studio_sdk.core.api_error import ApiError

    ls = LabelStudio(base_url=request["url"], api_key=request["token"], timeout=120)
    status = 0
    try:
        response = STEPS[request["step"]](ls, request)
    except Refused as error:
        response, status = {"error": str(error)}, 2
    except ApiError as error:
        if error.status_code == 401:
            reason = "the API token was refused (--token / ENDOCAUSAL_LS_TOKEN; the data folder keeps its first token)"
        else:
            reason = f"HTTP {error.status_code}: {str(error.body)[:500]}"
        response, status = {"error": f"{request['url']}: {reason}"}, 2
    except OSError as error:  # httpx's connection errors derive from neither; see below
        response, status = {"error": f"{request['url']}: {error}"}, 2
    except Exception as error:
        if type(error).__module__.startswith("httpx"):
            response, status = {"error": f"{request['url']}: {type(error).__name__}: {error}"}, 2
        else:
            raise
    with open(response_path, "w") as handle:
        json.dump(response, handle)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
