"""``endocausal`` commands for people, not stages: schema export, provenance, proposal quality, depth error."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from pipeline.cli.app import PARAMS, app, fail
from pipeline.cli.stages import pointmaps_app

PANEL = "Tools"

schema_app = typer.Typer(no_args_is_help=True, help="Data contracts for auditors.")
proposals_app = typer.Typer(no_args_is_help=True, help="Proposal quality figures.")
app.add_typer(schema_app, name="schema", rich_help_panel=PANEL)
app.add_typer(proposals_app, name="proposals", rich_help_panel=PANEL)


@schema_app.command("export")
def schema_export(out: Path = typer.Argument(..., help="directory for the JSON Schema files")) -> None:
    """Write one JSON Schema per record model plus index.json."""
    from schemas.export import export_json_schemas

    written = export_json_schemas(out)
    typer.echo(f"wrote {len(written)} files to {out}")


@app.command(rich_help_panel=PANEL)
def provenance(
    episode: str = typer.Argument(None, help="episode id, e.g. sim-000-esophagus-original"),
    step: int = typer.Argument(None, help="decision step k (frame 4(k-1)); with EPISODE"),
    instance: str = typer.Option(None, "--instance", help="a reviewed instance (annotation id): alone, its chain"),
    transition: bool = typer.Option(False, "--transition", help="the step's transition sample, not its decision"),
    dataset: Path = typer.Option(Path("data/endocausal"), "--dataset", help="the assembled dataset"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (manifest paths are relative to it)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of text"),
) -> None:
    """Print where one label came from: raw files, proposal, review, hull, events, rules, augmentation, code."""
    from pipeline.core.dataset_layout import open_dataset
    from pipeline.tools.provenance import format_provenance, instance_provenance, sample_provenance

    if (episode is None) != (step is None) or (episode is None and instance is None):
        fail("give EPISODE and STEP, or --instance ID (or all three)")
    ds = open_dataset(dataset, raw)
    if episode is None:
        document = instance_provenance(ds, instance)
    else:
        document = sample_provenance(ds, episode, step, transition, instance)
    typer.echo(json.dumps(document, indent=2) if as_json else format_provenance(document))


@proposals_app.command("quality")
def proposals_quality(
    proposals: Path = typer.Option(Path("data/proposals/proposals.parquet"), help="proposals table"),
    groundtruth: Path = typer.Option(Path("data/groundtruth"), help="simulator ground truth"),
    realdata: Path = typer.Option(Path("../shared/realdata"), help="real frames with polyp masks (MANIFEST.csv)"),
    real: bool = typer.Option(True, "--real/--no-real", help="also score the polyp detector on the real frames"),
    fp_iou: float = typer.Option(0.1, min=0, max=1, help="below this IoU with every instance: a false positive"),
    params: Path = PARAMS,
) -> None:
    """Print mean IoU per class and backend on the simulator, and polyp IoU on real frames."""
    from pipeline.config import load_params
    from pipeline.tools.proposal_quality import (
        classical_polyp_mask,
        format_real,
        format_simulator,
        mean_by_dataset,
        real_pairs,
        real_polyp_ious,
        simulator_quality,
    )
    from schemas.records import Proposal
    from schemas.tables import read_records

    p = load_params(params)
    if real and not (realdata / "MANIFEST.csv").is_file():
        fail(f"{realdata}: no MANIFEST.csv (pass --realdata, or --no-real)")
    results = simulator_quality(read_records(proposals, Proposal), groundtruth, p.propose.min_area_px, fp_iou)
    typer.echo(f"simulator ({proposals}, instances of at least {p.propose.min_area_px} px):")
    typer.echo(format_simulator(results))
    if real:
        scores = real_polyp_ious(real_pairs(realdata), classical_polyp_mask(p.propose.classical))
        typer.echo(f"real frames ({realdata}), classical polyp detector:")
        typer.echo(format_real(mean_by_dataset(scores)))


@pointmaps_app.command("error")
def pointmaps_error(
    groundtruth: Path = typer.Option(Path("data/groundtruth"), help="simulator ground truth"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (the simulated videos and intrinsics)"),
    realdata: Path = typer.Option(Path("../shared/realdata"), help="real frames with depth (DEPTH_MANIFEST.csv)"),
    frames: int = typer.Option(8, min=1, help="simulator frames per recording, evenly spaced"),
    real: bool = typer.Option(True, "--real/--no-real", help="also score the real frames"),
    params: Path = PARAMS,
) -> None:
    """Print each backend's scale-invariant depth error against simulator and real ground truth."""
    from pipeline.config import load_params
    from pipeline.tools.depth_error import backend_errors, format_errors, real_sequences, simulator_sequences

    if real and not (realdata / "DEPTH_MANIFEST.csv").is_file():
        fail(f"{realdata}: no DEPTH_MANIFEST.csv (pass --realdata, or --no-real)")

    def sequences():
        yield from simulator_sequences(groundtruth, raw, frames)
        if real:
            yield from real_sequences(realdata)

    typer.echo(format_errors(backend_errors(load_params(params).pointmaps, sequences)))


@app.command("dvc-deps", rich_help_panel=PANEL)
def dvc_deps(
    write: bool = typer.Option(False, "--write", help="rewrite dvc.yaml's code deps to what each stage imports"),
    root: Path = typer.Option(Path("."), help="the project (dvc.yaml, the packages)"),
) -> None:
    """Check that every DVC stage's deps cover the project modules its command imports, transitively."""
    from pipeline.tools.dvc_deps import stage_deps
    from pipeline.tools.dvc_deps import write as write_deps

    if write:
        changed = write_deps(root)
        typer.echo(f"dvc-deps: rewrote the code deps of {', '.join(changed) or 'no stage'}")
        return
    problems = [
        f"{s.stage}: {kind} {path}"
        for s in stage_deps(root)
        for kind, paths in (("imports, not in deps:", s.missing), ("lists, never imports:", s.unused))
        for path in paths
    ]
    for line in problems:
        typer.echo(line, err=True)
    if problems:
        fail(f"{len(problems)} stale code dep(s) in {root / 'dvc.yaml'} (fix with: endocausal dvc-deps --write)")
    typer.echo("dvc-deps: every stage's deps cover the code it runs")


@app.command("results-ablation", rich_help_panel=PANEL)
def results_ablation(
    exp_show: list[Path] = typer.Option(
        None,
        help="what `dvc exp show --json` printed (default: run it here); repeat it to gather the "
        "experiments of several workspaces or machines into one table",
    ),
    out: Path = typer.Option(
        Path("reports/table_ablation_experiments.md"),
        help="the Markdown table (reports/table_ablation.md is the results stage's: the rows dvc repro ran)",
    ),
) -> None:
    """The ablation table (one row per train.ablation setting) from the DVC experiments, beside the paper's rows.

    Run the experiments first, e.g. `dvc exp run --queue -S train.ablation.reasoning=false`
    (one per switch), then `dvc queue start`."""
    import subprocess

    from pipeline.stages.results import write_ablation_table

    listings = []
    for path in exp_show or []:
        if not path.is_file():
            fail(f"--exp-show {path}: no such file")
        listings.append((path.read_text(), str(path)))
    if not listings:
        done = subprocess.run(["dvc", "exp", "show", "--json"], capture_output=True, text=True)
        if done.returncode:
            fail(f"dvc exp show --json failed: {done.stderr.strip()[-500:]}")
        listings.append((done.stdout, "dvc exp show --json"))
    typer.echo(write_ablation_table(listings, out), nl=False)


@app.command("loss-curves", rich_help_panel=PANEL)
def loss_curves(
    stages: list[Path] = typer.Argument(
        None, help="dvclive directories in training order (default: metrics/train_stage1 metrics/train_stage2)"
    ),
    out: Path = typer.Option(Path("reports/loss_curves.png"), help="the PNG"),
    window: int = typer.Option(50, min=1, help="steps in the moving mean"),
    params: Path = PARAMS,
) -> None:
    """Draw the LM and total training losses of the stages on one step axis (PNG), ln(vocabulary) marked."""
    from pipeline.config import load_params
    from pipeline.tools.loss_curves import backbone_vocab_size, draw_loss_curves, stage_series

    dirs = stages or [Path("metrics/train_stage1"), Path("metrics/train_stage2")]
    series = stage_series(dirs, [d.name.removeprefix("train_") for d in dirs])
    vocab = backbone_vocab_size(Path(load_params(params).train.backbone.checkpoint))
    written = draw_loss_curves(series, vocab, out, window)
    typer.echo(f"wrote {written}")


@app.command("navigation-ceiling", rich_help_panel=PANEL)
def navigation_ceiling(
    dataset: Path = typer.Option(Path("data/endocausal"), "--dataset", help="the assembled dataset"),
    split: str = typer.Option("test", help="the split scored (the lookup is fitted on train)"),
    predictions: Path = typer.Option(
        None, help="a policy's predictions.jsonl on that split: also its named target per opening area"
    ),
    out: Path = typer.Option(None, help="also write the figures here (JSON)"),
    params: Path = PARAMS,
) -> None:
    """How much of the navigation state the prompt holds: the accuracy of a perfect reader of the
    opening's area (now and in the history frames) and the executed reconstruction state."""
    from pipeline.config import load_params
    from pipeline.tools.navigation_ceiling import navigation_ceiling as measure

    p = load_params(params)
    if predictions is not None and not predictions.is_file():
        fail(f"--predictions {predictions}: no such file")
    try:
        result = measure(
            dataset, p.train.prompt.history, p.labels.stride, tuple(p.train.prompt.image_size), "train", split,
            predictions,
        )  # fmt: skip
    except (ValueError, FileNotFoundError) as error:
        fail(f"{dataset}: {error}")
    typer.echo(f"navigation state on {split} ({result['decisions']} decisions), a lookup fitted on train:")
    typer.echo(f"  the majority state: {result['majority_state']:.1f} %")
    for name, value in result["ceilings"].items():
        typer.echo(f"  {name}: {value:.1f} %")
    for area, named in result.get("named_target_by_opening_area", {}).items():
        typer.echo(
            f"  opening {area}: {named['decisions']} decisions, target named right {named['named_right']:.1f} %, "
            f"stenosis named {named['named_stenosis']:.1f} %"
        )
    if out is not None:
        from schemas.atomic import atomic_path

        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(result, indent=2) + "\n")
