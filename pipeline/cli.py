"""The ``endocausal`` command line: one subcommand per DVC stage, plus tools for people.

Each stage command reads its numbers from params.yaml (the file DVC tracks), so
``dvc exp run -S key=value`` changes what the stage does without touching dvc.yaml.
Heavy modules are imported inside the commands to keep ``--help`` fast.
"""
from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, help=__doc__.split("\n")[0])
schema_app = typer.Typer(no_args_is_help=True, help="Data contracts for auditors.")
bench_app = typer.Typer(no_args_is_help=True, help="Throughput benchmarks.")
app.add_typer(schema_app, name="schema")
app.add_typer(bench_app, name="bench")

PARAMS = typer.Option(Path("params.yaml"), "--params", help="parameters file (params.yaml)")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code=1)


@app.command()
def sample(
    out: Path = typer.Option(Path("data/raw"), help="raw recordings, in the lab layout"),
    annotations: Path = typer.Option(Path("data/annotations/cvat"), help="reviewed CVAT XML, one per recording"),
    groundtruth: Path = typer.Option(Path("data/groundtruth"), help="simulator ground truth, kept apart"),
    params: Path = PARAMS,
) -> None:
    """Simulate phantom recordings (the embedded sample data)."""
    from pipeline.config import load_params
    from pipeline.phantom.sample import write_sample

    write_sample(load_params(params), out, annotations, groundtruth)


@schema_app.command("export")
def schema_export(out: Path = typer.Argument(..., help="directory for the JSON Schema files")) -> None:
    """Write one JSON Schema per record model plus index.json."""
    from schemas.export import export_json_schemas

    written = export_json_schemas(out)
    typer.echo(f"wrote {len(written)} files to {out}")


@app.command()
def ingest(
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings, one directory each"),
    out: Path = typer.Option(Path("data/ingest"), help="output directory (replaced atomically)"),
    params: Path = PARAMS,
) -> None:
    """Validate raw recordings, checksum them and write manifest, recordings and frames tables."""
    from pipeline.config import ParamsError, load_params
    from pipeline.ingest import IngestError
    from pipeline.ingest import ingest as run_ingest

    try:
        summary = run_ingest(raw, out, load_params(params))
    except (IngestError, ParamsError) as exc:
        _fail(str(exc))
    typer.echo(str(summary))


@bench_app.command("render")
def bench_render_command(
    frames: int = typer.Option(120, min=1, help="frames rendered per organ"),
    params: Path = PARAMS,
) -> None:
    """Print the phantom renderer's frames/s at the sample resolution."""
    from pipeline.bench import bench_render
    from pipeline.config import load_params

    p = load_params(params)
    for organ, fps in bench_render(p, frames).items():
        typer.echo(f"render {organ}: {fps:.1f} frames/s at {p.sample.width}x{p.sample.height} (1 core)")
