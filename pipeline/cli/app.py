"""The root ``endocausal`` command and its one error path.

Every error a user can act on derives from ``schemas.errors.EndoCausalError``; the root
group reports it once, as ``error: <message>`` on stderr with exit status 1 and no
traceback. ``endocausal --debug ...`` lets it propagate with its traceback instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import typer
from typer.core import TyperGroup

from schemas.errors import EndoCausalError

_DEBUG = "endocausal.debug"


class _ReportingGroup(TyperGroup):
    """The root group: runs the subcommand and turns an ``EndoCausalError`` into ``error: ...``."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except EndoCausalError as exc:
            if ctx.meta.get(_DEBUG):
                raise
            fail(str(exc))


app = typer.Typer(
    cls=_ReportingGroup,
    no_args_is_help=True,
    add_completion=False,
    help="EndoCausal: the dataset pipeline's stages (one per DVC stage), tools and benchmarks.",
)

PARAMS = typer.Option(Path("params.yaml"), "--params", help="parameters file (params.yaml)")


@app.callback()
def _root(
    ctx: typer.Context,
    debug: bool = typer.Option(False, "--debug", help="show the traceback of an error instead of one line"),
) -> None:
    ctx.meta[_DEBUG] = debug


def fail(message: str) -> None:
    """Report a usage error the way every ``EndoCausalError`` is reported, and exit 1."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code=1)
