"""``endocausal review serve`` / ``review pull``: the annotators' path through Label Studio.

``serve`` starts Label Studio from ``.venv-labelstudio`` on loopback with its data in
``.labelstudio/``, creates (or reuses) the project with our label config, gives it the local
storage that serves the frames of ``export_review``, imports the tasks it does not have yet
and waits until Ctrl-C. ``pull`` exports every task through the API into ``review.dir``,
rewriting the file only when its bytes change, so ``dvc repro`` re-runs only what changed.
"""

from __future__ import annotations

import json
import signal
import tempfile
from pathlib import Path

import typer

from pipeline.cli.app import PARAMS, app, fail

PANEL = "Tools"
EXPORT_NAME = "label-studio.json"

review_app = typer.Typer(no_args_is_help=True, help="Review the proposals in Label Studio (serve, then pull).")
app.add_typer(review_app, name="review", rich_help_panel=PANEL)

VENV = typer.Option(Path(".venv-labelstudio"), "--venv", help="the Label Studio environment (make labelstudio-env)")
TITLE = typer.Option("EndoCausal review", "--title", help="the Label Studio project's title")
TOKEN = typer.Option(None, "--token", help="API token (env ENDOCAUSAL_LS_TOKEN, default endocausal0local0review0token)")


class _Stop(Exception):
    """SIGTERM, handled like Ctrl-C."""


def _raise_stop(signum: int, frame: object) -> None:
    raise _Stop


@review_app.command("serve")
def serve(
    tasks: Path = typer.Option(
        Path("data/review_tasks/labelstudio"),
        "--tasks",
        help="export_review's Label Studio folder (tasks.json, frames/)",
    ),
    port: int = typer.Option(8080, "--port", min=1, max=65535, help="port on 127.0.0.1"),
    data_dir: Path = typer.Option(Path(".labelstudio"), "--data-dir", help="Label Studio's database and log"),
    venv: Path = VENV,
    title: str = TITLE,
    username: str = typer.Option(
        None, "--username", help="login e-mail (env ENDOCAUSAL_LS_USERNAME, default reviewer@endocausal.local)"
    ),
    password: str = typer.Option(
        None, "--password", help="login password (env ENDOCAUSAL_LS_PASSWORD, default endocausal-review)"
    ),
    token: str = TOKEN,
) -> None:
    """Start Label Studio on loopback with the review tasks and their proposals; Ctrl-C stops it."""
    from annotator.labelstudio import LABEL_CONFIG
    from annotator.labelstudio_server import Login, drive, executable, start_server

    tasks_file, frames = tasks / "tasks.json", tasks / "frames"
    if not tasks_file.is_file():
        fail(f"{tasks_file} is missing: run `dvc repro export_review` first (or pass --tasks)")
    if not frames.is_dir():
        fail(f"{frames} is missing: the task images come from `dvc repro export_review`")
    try:
        review_tasks = json.loads(tasks_file.read_bytes())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        fail(f"{tasks_file}: not a JSON list of tasks ({error})")
    executable(venv, "label-studio")
    login = Login.from_env(username, password, token)

    # SIGTERM stops it like Ctrl-C; SIGINT is set explicitly, as a shell's `&` starts it ignored.
    previous = signal.signal(signal.SIGTERM, _raise_stop), signal.signal(signal.SIGINT, signal.default_int_handler)
    server = None
    try:
        typer.echo(f"review serve: starting Label Studio from {venv} on 127.0.0.1:{port}, data in {data_dir} ...")
        server = start_server(
            venv,
            data_dir,
            tasks,
            port,
            login,
            waiting=lambda s: typer.echo(f"review serve: still starting ({s:.0f} s)"),
        )
        setup = drive(
            venv,
            "setup",
            server.url,
            login.token,
            title=title,
            label_config=LABEL_CONFIG,
            tasks=review_tasks,
            frames_dir=str(frames.resolve()),
        )
        verb = "created" if setup["created"] else "reused"
        typer.echo(
            f"review serve: project {title!r} (id {setup['project']}) {verb}: {setup['imported']} task(s) imported, "
            f"{setup['kept']} already there; frames served from {frames}"
        )
        typer.echo(f"Label Studio: {server.url}/projects/{setup['project']}/data")
        typer.echo(f"login: {login.username} / {login.password} (API token {login.token})")
        typer.echo("review, submit, then `endocausal review pull`; Ctrl-C stops the server")
        status = server.process.wait()
        fail(f"Label Studio exited with status {status}; its log {server.log} ends:\n{server.log_tail()}")
    except (KeyboardInterrupt, _Stop):
        typer.echo("review serve: stopping Label Studio ...")
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
        if server is not None:
            server.stop()
    typer.echo("review serve: stopped")


@review_app.command("pull")
def pull(
    url: str = typer.Option("http://127.0.0.1:8080", "--url", help="the Label Studio of `review serve`"),
    out: Path = typer.Option(None, "--out", help=f"export file (default: params review.dir / {EXPORT_NAME})"),
    venv: Path = VENV,
    title: str = TITLE,
    token: str = TOKEN,
    params: Path = PARAMS,
) -> None:
    """Export every task's annotations (JSON) into review.dir; the file is rewritten only when it changed."""
    from annotator.labelstudio_server import (
        Login,
        drive,
        executable,
        export_summary,
        normalized_export,
        require_server,
        write_if_changed,
    )

    executable(venv, "python")
    if out is None:
        from pipeline.config import load_params

        review = load_params(params).review
        if review.format != "labelstudio":
            fail(
                f"{params}: review.format is {review.format!r}, so review-import would not read a Label Studio "
                "export: set review.format: labelstudio and review.dir (e.g. data/reviewed/labelstudio), "
                "or pass --out"
            )
        out = Path(review.dir) / EXPORT_NAME
    url = url.rstrip("/")
    require_server(url)
    with tempfile.TemporaryDirectory(prefix="endocausal-pull-") as tmp:
        raw_path = Path(tmp) / "export.json"
        drive(venv, "pull", url, Login.from_env(token=token).token, title=title, export=str(raw_path))
        raw = raw_path.read_bytes()
    data = normalized_export(raw)
    written = write_if_changed(out, data)
    total, done = export_summary(data)
    typer.echo(f"review pull: {total} task(s), {done} submitted -> {out} ({'written' if written else 'unchanged'})")
    if done < total:
        typer.echo(
            f"review pull: {total - done} task(s) not submitted yet: review-import fails on them unless "
            "review.lenient is true"
        )
