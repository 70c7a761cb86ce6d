"""A Label Studio server on loopback for the annotators, and its SDK driver.

Label Studio and its SDK live in ``.venv-labelstudio`` (``make labelstudio-env``; their pins
clash with ours). This module starts ``label-studio`` from there as a process group of its
own, waits for ``/health``, stops it (SIGTERM to the group, SIGKILL after a timeout), and
runs the SDK steps of ``annotator/labelstudio_driver.py`` with that environment's Python,
exchanging JSON files. Used by ``endocausal review serve`` / ``review pull`` and the slow tests.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError

DRIVER = Path(__file__).with_name("labelstudio_driver.py")
DEFAULT_VENV = Path(".venv-labelstudio")
DEFAULT_TITLE = "EndoCausal review"
STARTUP_TIMEOUT_S = 600  # a first start migrates a fresh database: 2 to 4 minutes on 2 busy cores
STOP_TIMEOUT_S = 30
DRIVER_TIMEOUT_S = 300

# Defaults of the login; each can be set by option or by these environment variables.
USERNAME_ENV, PASSWORD_ENV, TOKEN_ENV = "ENDOCAUSAL_LS_USERNAME", "ENDOCAUSAL_LS_PASSWORD", "ENDOCAUSAL_LS_TOKEN"
DEFAULT_USERNAME = "reviewer@endocausal.local"
DEFAULT_PASSWORD = "endocausal-review"
DEFAULT_TOKEN = "endocausal0local0review0token"


class LabelStudioError(EndoCausalError, RuntimeError):
    """Label Studio is missing, not running, or refused a request."""


@dataclass(frozen=True)
class Login:
    username: str
    password: str
    token: str

    @classmethod
    def from_env(cls, username: str | None = None, password: str | None = None, token: str | None = None) -> Login:
        """Options first, then ENDOCAUSAL_LS_USERNAME / _PASSWORD / _TOKEN, then the defaults."""
        return cls(
            username or os.environ.get(USERNAME_ENV) or DEFAULT_USERNAME,
            password or os.environ.get(PASSWORD_ENV) or DEFAULT_PASSWORD,
            token or os.environ.get(TOKEN_ENV) or DEFAULT_TOKEN,
        )


def executable(venv: Path, name: str) -> Path:
    """``venv/bin/name``, or a LabelStudioError saying how to build the environment."""
    path = venv / "bin" / name
    if not path.exists():
        raise LabelStudioError(f"{path} is missing: build the Label Studio environment with `make labelstudio-env`")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_in_use(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def healthy(url: str, timeout_s: float = 2.0) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/health", timeout=timeout_s) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def require_server(url: str) -> None:
    """Fail unless a server answers ``/health``; a busy one gets 30 s to answer (Label Studio's
    development server took over 2 s on a loaded 2-core machine)."""
    if not healthy(url, timeout_s=30.0):
        raise LabelStudioError(
            f"no Label Studio answers at {url}/health: start it with `endocausal review serve` (or pass --url)"
        )


def server_env(data_dir: Path, document_root: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of ``label-studio start``: its data in ``data_dir``, local files served
    from ``document_root``, the legacy token on, and nothing that calls out (offline)."""
    env = dict(os.environ if base is None else base)
    env.pop("PYTHONPATH", None)  # the project's packages must not shadow Label Studio's
    return env | {
        "LABEL_STUDIO_BASE_DATA_DIR": str(data_dir.resolve()),
        "LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED": "true",
        "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT": str(document_root.resolve()),
        "LABEL_STUDIO_ENABLE_LEGACY_API_TOKEN": "true",
        "LATEST_VERSION_CHECK": "false",  # no PyPI look-up at start-up
        "COLLECT_ANALYTICS": "false",
        "SENTRY_DSN": "",
        "FRONTEND_SENTRY_DSN": "",
    }


@dataclass
class Server:
    """A running ``label-studio start`` (its own process group) and where it logs."""

    process: subprocess.Popen
    url: str
    log: Path

    def log_tail(self, chars: int = 4000) -> str:
        return self.log.read_text(errors="replace")[-chars:] if self.log.is_file() else ""

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM to the server's process group, SIGKILL if it still runs after ``timeout``."""
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGTERM)
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
            except ProcessLookupError:
                self.process.wait()
        return self.process.returncode


def start_server(
    venv: Path,
    data_dir: Path,
    document_root: Path,
    port: int,
    login: Login,
    timeout: float = STARTUP_TIMEOUT_S,
    waiting: Callable[[float], None] | None = None,
) -> Server:
    """Start Label Studio on 127.0.0.1:``port`` and wait until ``/health`` answers.

    Its data (SQLite database, media, the log ``label-studio.log``) lives in ``data_dir``.
    The login is created on the first start only; a later start keeps the first one.
    ``waiting(seconds)`` is called about every 10 s while it starts.
    """
    binary = executable(venv, "label-studio")
    if port_in_use(port):
        raise LabelStudioError(f"127.0.0.1:{port} is already in use (another Label Studio?): pass another --port")
    data_dir.mkdir(parents=True, exist_ok=True)
    url = f"http://127.0.0.1:{port}"
    log = data_dir / "label-studio.log"
    command = [str(binary), "start", "--no-browser", "--internal-host", "127.0.0.1", "--port", str(port)]
    command += ["--username", login.username, "--password", login.password, "--user-token", login.token]
    with log.open("ab") as handle:
        process = subprocess.Popen(
            command,
            cwd=data_dir,
            env=server_env(data_dir, document_root),
            stdin=subprocess.DEVNULL,
            stdout=handle,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own group: a terminal's Ctrl-C reaches us, we stop it
        )
    server = Server(process, url, log)
    start, reported = time.monotonic(), 0.0
    try:
        while not healthy(url):
            elapsed = time.monotonic() - start
            if process.poll() is not None or elapsed > timeout:
                state = f"exited with status {process.returncode}" if process.poll() is not None else "no /health"
                raise LabelStudioError(
                    f"Label Studio did not start ({state} after {elapsed:.0f} s); its log {log} ends:\n"
                    + server.log_tail()
                )
            if waiting is not None and elapsed - reported >= 10:
                waiting(elapsed)
                reported = elapsed
            time.sleep(0.5)
    except BaseException:
        server.stop()
        raise
    return server


def drive(venv: Path, step: str, url: str, token: str, **request: Any) -> dict[str, Any]:
    """Run one step of the SDK driver with the Label Studio environment's Python."""
    python = executable(venv, "python")
    with tempfile.TemporaryDirectory(prefix="endocausal-ls-") as tmp:
        request_path, response_path = Path(tmp) / "request.json", Path(tmp) / "response.json"
        request_path.write_text(json.dumps(request | {"step": step, "url": url, "token": token}))
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        try:
            run = subprocess.run(
                [str(python), "-I", str(DRIVER), str(request_path), str(response_path)],
                capture_output=True,
                text=True,
                timeout=DRIVER_TIMEOUT_S,
                env=env,
            )
        except subprocess.TimeoutExpired as error:
            raise LabelStudioError(f"{url}: the Label Studio {step} step took over {DRIVER_TIMEOUT_S} s") from error
        response = json.loads(response_path.read_text()) if response_path.is_file() else {}
        if "error" in response:
            raise LabelStudioError(response["error"])
        if run.returncode != 0:
            raise LabelStudioError(f"{DRIVER} {step} failed (status {run.returncode}):\n{run.stderr[-4000:]}")
        return response


# Export fields that change with the clock alone ("created_ago": "3 minutes"), not with the review.
VOLATILE_KEYS = frozenset({"created_ago"})


def _without_volatile(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_volatile(v) for k, v in value.items() if k not in VOLATILE_KEYS}
    if isinstance(value, list):
        return [_without_volatile(v) for v in value]
    return value


def normalized_export(raw: bytes) -> bytes:
    """A Label Studio JSON export as stable bytes: tasks by id, keys sorted, one layout, the
    clock-only fields (VOLATILE_KEYS) dropped, so an unchanged project gives the same file."""
    tasks = _without_volatile(json.loads(raw))
    if isinstance(tasks, list):
        tasks.sort(key=lambda t: t.get("id", 0) if isinstance(t, dict) else 0)
    return (json.dumps(tasks, indent=1, sort_keys=True, ensure_ascii=False) + "\n").encode()


def write_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` (atomically) unless it already holds exactly these bytes;
    True when written. An untouched file keeps its time stamp and DVC sees no change."""
    if path.is_file() and path.read_bytes() == data:
        return False
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return True


def export_summary(raw: bytes) -> tuple[int, int]:
    """(tasks, tasks with a submitted annotation) of a JSON export."""
    tasks = json.loads(raw)
    done = sum(
        any(isinstance(a, dict) and not a.get("was_cancelled") for a in (t.get("annotations") or []))
        for t in tasks
        if isinstance(t, dict)
    )
    return len(tasks), done
