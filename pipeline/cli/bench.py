"""``endocausal bench ...``: throughput benchmarks (printed, never asserted in tests)."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cli.app import PARAMS, app, fail
from schemas.vocab import Precision, Split

bench_app = typer.Typer(no_args_is_help=True, help="Throughput benchmarks.")
app.add_typer(bench_app, name="bench", rich_help_panel="Benchmarks")


@bench_app.command("render")
def render(
    frames: int = typer.Option(120, min=1, help="frames rendered per organ"),
    params: Path = PARAMS,
) -> None:
    """Print the phantom renderer's frames/s at the sample resolution."""
    from pipeline.config import load_params
    from pipeline.tools.bench_render import bench_render

    p = load_params(params)
    for organ, fps in bench_render(p, frames).items():
        typer.echo(
            f"render {organ}: {fps['raster']:.1f} frames/s at {p.sample.width}x{p.sample.height} (1 core); "
            f"the ray marcher before: {fps['ray_march']:.1f} frames/s (x{fps['raster'] / fps['ray_march']:.1f})"
        )


@bench_app.command("labels")
def labels(
    out: Path = typer.Option(Path("build/bench-labels"), help="where the generated set and outputs go"),
    episodes: int = typer.Option(400, min=1),
    frames: int = typer.Option(2000, min=100),
    params: Path = PARAMS,
) -> None:
    """Time hulls and labels on a generated full-scale annotation set (frames/s, peak memory)."""
    from pipeline.config import load_params
    from pipeline.tools.bench_labels import bench_labels

    for line in bench_labels(load_params(params), out, episodes, frames):
        typer.echo(line)


@bench_app.command("loader")
def loader(
    root: Path = typer.Option(Path("data/endocausal"), help="the assembled dataset"),
    split: Split = typer.Option(Split.TRAIN, "--split", help="the split to load"),
    batches: int = typer.Option(200, min=2, help="batches the frame cache path is timed on"),
    reference_batches: int = typer.Option(20, min=2, help="batches the reference path is timed on"),
    cache: Path = typer.Option(None, help="frame cache directory (default: a temporary one, built in the run)"),
    params: Path = PARAMS,
) -> None:
    """Samples/s of training batches (the next train.chunk_length decisions of the active recipe's
    episodes_per_step episodes, at the policy's train.prompt image size and history) through a 2-worker
    DataLoader: the frame cache against the reference path in the same run, peak memory, and the
    measured bytes per episode scaled to full size."""
    from pipeline.config import load_params
    from training.loader_bench import bench_loader
    from training.recipe import resolve_recipe

    train = load_params(params).train
    size = (train.prompt.image_size[0], train.prompt.image_size[1])
    recipe = resolve_recipe(train)[1]
    lines = bench_loader(
        root,
        split,
        train.prompt.history,
        size,
        train.chunk_length,
        recipe.open_episodes,
        recipe.episodes_per_step,
        batches,
        reference_batches,
        cache_dir=cache,
    )
    for line in lines:
        typer.echo(line)


@bench_app.command("policy")
def policy(
    checkpoint: Path = typer.Option(Path("models/stage2"), help="a StenoVLA-3D checkpoint (ignored with --full-size)"),
    full_size: bool = typer.Option(False, "--full-size", help="the 2B architecture (train.full_size), random weights"),
    dtype: Precision = typer.Option(Precision.BFLOAT16, help="--full-size: the weights' precision"),
    device: str = typer.Option(None, help="auto | cpu | cuda[:n] (default: train.device)"),
    params: Path = PARAMS,
) -> None:
    """Seconds per decision (six fields, max_new_tokens forced, greedy) with and without the KV cache."""
    from pipeline.config import load_params
    from training.device import resolve_device
    from training.latency import bench_policy, full_size_policy
    from training.policy import StenoVLAPolicy

    p = load_params(params)
    if device is not None:
        p = p.model_copy(update={"train": p.train.model_copy(update={"device": device})})
    if full_size:
        policy = full_size_policy(p, resolve_device(p.train.device), dtype)
        arch = p.train.full_size
        label = f"full-size Qwen3-VL (d = {arch.hidden_size}, {arch.layers} layers), random weights"
    elif not (checkpoint / "config.json").is_file():
        fail(f"{checkpoint}: not a StenoVLA-3D checkpoint (train it, or pass --full-size)")
    else:
        policy = StenoVLAPolicy.from_checkpoint(checkpoint, p.train)
        label = f"{checkpoint} ({policy.model.spec.backbone.checkpoint})"
    for line in bench_policy(policy, p, label):
        typer.echo(line)


@bench_app.command("trials")
def trials(
    checkpoint: Path = typer.Option(Path("models/stage2"), help="a StenoVLA-3D checkpoint"),
    count: int = typer.Option(4, "--trials", min=1, help="the first trials of the protocol to run"),
    out: Path = typer.Option(Path("build/bench-trials"), help="where the trials' logs and videos go"),
    params: Path = PARAMS,
) -> None:
    """Wall time of simulated StenoVLA-3D trials one at a time and in lockstep (one batch), one process."""
    from pipeline.config import load_params
    from pipeline.tools.bench_trials import bench_trials

    if not (checkpoint / "config.json").is_file():
        fail(f"{checkpoint}: not a StenoVLA-3D checkpoint (train it with dvc repro train)")
    for line in bench_trials(load_params(params), checkpoint, count, out):
        typer.echo(line)
