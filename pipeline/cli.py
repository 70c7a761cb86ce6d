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
    from pipeline.stages.sample import write_sample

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
    from pipeline.core.raw_checks import IngestError
    from pipeline.stages.ingest import ingest as run_ingest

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
    from pipeline.config import load_params
    from pipeline.tools.bench_render import bench_render

    p = load_params(params)
    for organ, fps in bench_render(p, frames).items():
        typer.echo(f"render {organ}: {fps:.1f} frames/s at {p.sample.width}x{p.sample.height} (1 core)")


@app.command()
def propose(
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings"),
    out: Path = typer.Option(Path("data/proposals/proposals.parquet"), help="proposals table"),
    params: Path = PARAMS,
) -> None:
    """Propose instance masks for every recording (SAM 3 or the classical proposer)."""
    from pipeline.config import load_params
    from pipeline.stages.propose import propose as run_propose

    p = load_params(params)
    typer.echo(
        f"propose ({p.propose.backend.value}): {run_propose(ingest_dir / 'recordings.parquet', raw, out, p)} "
        f"proposals -> {out}"
    )


@app.command("export-review")
def export_review_command(
    proposals: Path = typer.Option(Path("data/proposals/proposals.parquet"), help="proposals table"),
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (frames for Label Studio)"),
    out: Path = typer.Option(Path("data/review_tasks"), help="review tasks, one folder per tool"),
    params: Path = PARAMS,
) -> None:
    """Export proposals as review tasks (CVAT for video, COCO, Label Studio)."""
    from pipeline.config import load_params
    from pipeline.stages.export_review import export_review

    n = export_review(proposals, ingest_dir, raw, out, load_params(params))
    typer.echo(f"export-review: {n} recordings -> {out}")


@app.command("review-import")
def review_import_command(
    reviewed: Path = typer.Option(None, help="reviewed files (default: params review.dir)"),
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    proposals: Path = typer.Option(Path("data/proposals/proposals.parquet"), help="proposals table"),
    out: Path = typer.Option(Path("data/review"), help="reviewed instances, events and report"),
    lenient: bool = typer.Option(None, "--lenient/--strict", help="quarantine bad elements (default: params)"),
    params: Path = PARAMS,
) -> None:
    """Import the annotators' reviewed files and match them to the proposals."""
    from annotator.review import ImportFailed
    from pipeline.config import load_params
    from pipeline.stages.review_import import review_import

    p = load_params(params)
    if lenient is not None:
        p = p.model_copy(update={"review": p.review.model_copy(update={"lenient": lenient})})
    try:
        summary = review_import(reviewed or Path(p.review.dir), ingest_dir, proposals, out, p)
    except ImportFailed as exc:
        _fail(str(exc))
    typer.echo(str(summary))


proposals_app = typer.Typer(no_args_is_help=True, help="Proposal quality figures.")
app.add_typer(proposals_app, name="proposals")


@proposals_app.command("quality")
def proposals_quality_command(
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
        _fail(f"{realdata}: no MANIFEST.csv (pass --realdata, or --no-real)")
    results = simulator_quality(read_records(proposals, Proposal), groundtruth, p.propose.min_area_px, fp_iou)
    typer.echo(f"simulator ({proposals}, instances of at least {p.propose.min_area_px} px):")
    typer.echo(format_simulator(results))
    if real:
        scores = real_polyp_ious(real_pairs(realdata), classical_polyp_mask(p.propose.classical))
        typer.echo(f"real frames ({realdata}), classical polyp detector:")
        typer.echo(format_real(mean_by_dataset(scores)))


@app.command("hulls")
def hulls_command(
    instances: Path = typer.Option(Path("data/review/instances.parquet"), help="reviewed instances table"),
    out: Path = typer.Option(Path("data/labels/hulls.parquet"), help="convex hulls table"),
    params: Path = PARAMS,
) -> None:
    """Convex hull, centroid, area and bounding box of every reviewed instance."""
    from pipeline.config import load_params
    from pipeline.stages.hulls import hulls

    typer.echo(f"{hulls(instances, out, load_params(params))} -> {out}")


@app.command()
def labels(
    hulls: Path = typer.Option(Path("data/labels/hulls.parquet"), help="convex hulls of the reviewed instances"),
    review: Path = typer.Option(Path("data/review"), help="review-import outputs (events, instances)"),
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    out: Path = typer.Option(Path("data/labels"), help="folder of decisions.parquet and episodes.parquet"),
    params: Path = PARAMS,
) -> None:
    """Label every episode: navigation states, actions, reconstruction, safety, memory, reasoning."""
    from pipeline.config import load_params
    from pipeline.rules.opening_shape import OpeningShapeError
    from pipeline.rules.timeline import TimelineError
    from pipeline.stages.labels import label

    try:
        episodes, decisions = label(hulls, review, ingest_dir, out, load_params(params))
    except (TimelineError, OpeningShapeError) as exc:
        _fail(str(exc))
    typer.echo(f"labels: {episodes} episodes, {decisions} decision steps -> {out}")


@bench_app.command("labels")
def bench_labels_command(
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


@app.command("split")
def split_command(
    recordings: Path = typer.Option(Path("data/ingest/recordings.parquet"), help="ingested recordings table"),
    decisions: Path = typer.Option(Path("data/labels/decisions.parquet"), help="decisions table"),
    out: Path = typer.Option(Path("data/split"), help="folder of assignments.parquet and decisions.parquet"),
    params: Path = PARAMS,
) -> None:
    """Assign each recording to train, val or test (stratified by organ) and check for leakage."""
    from pipeline.config import load_params
    from pipeline.core.split import SplitError
    from pipeline.stages.split import split

    try:
        summary = split(recordings, decisions, out, load_params(params))
    except SplitError as exc:
        _fail(str(exc))
    typer.echo(str(summary))


@app.command("augment")
def augment_command(
    assignments: Path = typer.Option(Path("data/split/assignments.parquet"), help="split assignments table"),
    hulls: Path = typer.Option(Path("data/labels/hulls.parquet"), help="convex hulls of the reviewed instances"),
    review: Path = typer.Option(Path("data/review"), help="review-import outputs (events, instances)"),
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (frames, when augment.write_frames)"),
    out: Path = typer.Option(Path("data/augment"), help="folder of variants, decisions and episodes tables"),
    params: Path = PARAMS,
) -> None:
    """Seeded, relabelled augmented variants of every training recording (SPEC 3.15)."""
    from pipeline.config import load_params
    from pipeline.core.augment import AugmentError
    from pipeline.rules.opening_shape import OpeningShapeError
    from pipeline.rules.timeline import TimelineError
    from pipeline.stages.augment import augment

    try:
        summary = augment(assignments, hulls, review, ingest_dir, raw, out, load_params(params))
    except (AugmentError, TimelineError, OpeningShapeError) as exc:
        _fail(str(exc))
    typer.echo(f"{summary} -> {out}")


pointmaps_app = typer.Typer(help="Point maps of the reconstruction-active frames (SPEC 3.16), and their depth error.")
app.add_typer(pointmaps_app, name="pointmaps")


@pointmaps_app.callback(invoke_without_command=True)
def pointmaps_command(
    ctx: typer.Context,
    decisions: Path = typer.Option(Path("data/labels/decisions.parquet"), help="decisions table"),
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings"),
    out: Path = typer.Option(Path("data/pointmaps"), help="one .npy per episode and index.parquet (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Write the [X, Y, Z, M] maps of every original episode's reconstruction-active frames."""
    if ctx.invoked_subcommand is not None:
        return
    from pipeline.config import load_params
    from pipeline.pointmaps import EstimatorUnavailable
    from pipeline.stages.pointmaps import pointmaps

    p = load_params(params)
    try:
        views = pointmaps(decisions, ingest_dir, raw, out, p)
    except EstimatorUnavailable as exc:
        _fail(str(exc))
    typer.echo(f"pointmaps ({p.pointmaps.backend}): {views} views -> {out}")


@pointmaps_app.command("error")
def pointmaps_error_command(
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
        _fail(f"{realdata}: no DEPTH_MANIFEST.csv (pass --realdata, or --no-real)")

    def sequences():
        yield from simulator_sequences(groundtruth, raw, frames)
        if real:
            yield from real_sequences(realdata)

    typer.echo(format_errors(backend_errors(load_params(params).pointmaps, sequences)))


@app.command("assemble")
def assemble_command(
    ingest_dir: Path = typer.Option(Path("data/ingest"), "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (the frames)"),
    review: Path = typer.Option(Path("data/review"), help="review-import outputs (events, instances)"),
    labels: Path = typer.Option(Path("data/labels"), help="labels outputs (hulls, episodes)"),
    split_dir: Path = typer.Option(Path("data/split"), "--split", help="split outputs"),
    augment_dir: Path = typer.Option(Path("data/augment"), "--augment", help="augment outputs"),
    pointmaps_dir: Path = typer.Option(Path("data/pointmaps"), "--pointmaps", help="point maps and their index"),
    proposals_dir: Path = typer.Option(Path("data/proposals"), "--proposals", help="propose outputs (proposals table)"),
    out: Path = typer.Option(Path("data/endocausal"), help="the dataset folder (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Assemble the released dataset: tables, frames, point maps, meta, plots and dataset card."""
    from pipeline.config import load_params
    from pipeline.core.split import SplitError
    from pipeline.stages.assemble import AssembleError, Inputs, assemble

    inputs = Inputs(ingest_dir, raw, review, labels, split_dir, augment_dir, pointmaps_dir, proposals_dir)
    try:
        info = assemble(inputs, out, load_params(params))
    except (AssembleError, SplitError) as exc:
        _fail(str(exc))
    counts = info["counts"]
    typer.echo(
        f"assemble {info['version']}: {counts['episodes']['original']} + {counts['episodes']['augmented']} episodes, "
        f"{sum(counts['decisions'].values())} decisions, {counts['frames']} frames -> {out}"
    )


@bench_app.command("loader")
def bench_loader_command(
    root: Path = typer.Option(Path("data/endocausal"), help="the assembled dataset"),
    split_name: str = typer.Option("train", "--split", help="train, val or test"),
    batch_size: int = typer.Option(16, min=1),
    batches: int = typer.Option(20, min=1, help="batches to time"),
) -> None:
    """Samples/s through a 2-worker DataLoader, and the measured bytes per episode scaled to full size."""
    from schemas.vocab import Split
    from training.dataset import bench_loader

    for line in bench_loader(root, Split(split_name), batch_size, batches):
        typer.echo(line)


@app.command("export-lerobot")
def export_lerobot_command(
    root: Path = typer.Option(Path("data/endocausal"), "--dataset", help="the assembled dataset"),
    out: Path = typer.Option(Path("data/lerobot"), help="the LeRobot v3.0 dataset folder (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Export the assembled dataset in the LeRobotDataset v3.0 layout (one frame per stride decision)."""
    from pipeline.config import load_params
    from pipeline.stages.export_lerobot import LeRobotExportError, export_lerobot

    loaded = load_params(params)
    try:
        info = export_lerobot(root, out, loaded.lerobot, loaded.ingest.fps, loaded.labels.stride)
    except LeRobotExportError as exc:
        _fail(str(exc))
    typer.echo(
        f"export-lerobot {info['codebase_version']}: {info['total_episodes']} episodes, "
        f"{info['total_frames']} frames at {info['fps']:g} fps -> {out}"
    )


@app.command("provenance")
def provenance_command(
    episode: str = typer.Argument(None, help="episode id, e.g. sim-000-esophagus-original"),
    step: int = typer.Argument(None, help="decision step k (frame 4(k-1)); with EPISODE"),
    instance: str = typer.Option(None, "--instance", help="a reviewed instance (annotation id): alone, its chain"),
    transition: bool = typer.Option(False, "--transition", help="the step's transition sample, not its decision"),
    dataset: Path = typer.Option(Path("data/endocausal"), "--dataset", help="the assembled dataset"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (manifest paths are relative to it)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of text"),
) -> None:
    """Print where one label came from: raw files, proposal, review, hull, events, rules, augmentation, code."""
    import json

    from pipeline.core.dataset_layout import DatasetDirError, open_dataset
    from pipeline.tools.provenance import ProvenanceError, format_provenance, instance_provenance, sample_provenance

    if (episode is None) != (step is None) or (episode is None and instance is None):
        _fail("give EPISODE and STEP, or --instance ID (or all three)")
    try:
        ds = open_dataset(dataset, raw)
        if episode is None:
            document = instance_provenance(ds, instance)
        else:
            document = sample_provenance(ds, episode, step, transition, instance)
    except (DatasetDirError, ProvenanceError) as exc:
        _fail(str(exc))
    typer.echo(json.dumps(document, indent=2) if as_json else format_provenance(document))


@app.command("audit")
def audit_command(
    dataset: Path = typer.Argument(Path("data/endocausal"), help="the assembled dataset"),
    raw: Path = typer.Option(Path("data/raw"), help="raw recordings (manifest paths are relative to it)"),
    out: Path = typer.Option(Path("data/audit"), help="report.html, violations.json and summary.json"),
    params: Path = PARAMS,
) -> None:
    """Re-verify a built dataset; exits non-zero listing each violation, and writes the audit report."""
    from pipeline.audit import AuditError, audit
    from pipeline.audit.report import write_report
    from pipeline.config import load_params

    p = load_params(params)
    try:
        result = audit(dataset, raw, p)
    except AuditError as exc:
        _fail(str(exc))
    report = write_report(result, out, p.audit.listed)
    checked = ", ".join(f"{n} {what}" for what, n in result.checked.items())
    if result.passed:
        typer.echo(f"audit passed: {dataset} ({checked}) -> {report}")
        return
    for violation in result.violations[: p.audit.listed]:
        typer.echo(str(violation), err=True)
    more = len(result.violations) - p.audit.listed
    if more > 0:
        typer.echo(f"... and {more} more in {out / 'violations.json'}", err=True)
    _fail(f"audit failed: {len(result.violations)} violation(s) in {dataset} -> {report}")


@app.command("robot-trial")
def robot_trial_command(
    policy: str = typer.Option("expert", help="expert (rule-based, simulator ground truth) | stenovla"),
    backend: str = typer.Option("sim", help="sim: phantom-simulator trials | hardware: the lab robot"),
    checkpoint: Path = typer.Option(None, help="StenoVLA-3D checkpoint directory (--policy stenovla)"),
    out: Path = typer.Option(None, help="logs and videos (default: reports/robot_trial/<policy>, or runs/...)"),
    metrics: Path = typer.Option(None, help="sim: DVC metrics JSON (default: metrics/robot_trial_<policy>.json)"),
    open_loop: Path = typer.Option(None, help="sim: open-loop evaluation metrics (semantic, action) for Table I"),
    dry_run: bool = typer.Option(False, "--dry-run", help="hardware: log the motor commands, open no serial port"),
    params: Path = PARAMS,
) -> None:
    """Closed-loop trials: simulated (success by the five criteria) or one run on the lab robot."""
    from datetime import UTC, datetime

    from pipeline.config import ParamsError, load_params
    from pipeline.stages.robot_trial import PolicyName, PolicySpec, hardware_run, robot_trial

    if policy not in {name.value for name in PolicyName}:
        _fail(f"--policy {policy!r}: expected expert or stenovla")
    if backend not in ("sim", "hardware"):
        _fail(f"--backend {backend!r}: expected sim or hardware")
    if policy == PolicyName.STENOVLA and (checkpoint is None or not checkpoint.is_dir()):
        _fail(f"--policy stenovla needs --checkpoint DIR of a trained StenoVLA-3D model (got {checkpoint})")
    if policy == PolicyName.EXPERT and backend == "hardware":
        _fail("the expert policy reads the simulator's ground truth: use --backend sim")
    if open_loop is not None and not open_loop.is_file():
        _fail(f"--open-loop {open_loop}: no such file")
    spec = PolicySpec(PolicyName(policy), checkpoint)
    try:
        p = load_params(params)
    except ParamsError as exc:
        _fail(str(exc))
    if backend == "sim":
        out = out or Path("reports/robot_trial") / policy
        metrics = metrics or Path("metrics") / f"robot_trial_{policy}.json"
        try:
            result = robot_trial(spec, out, metrics, p, open_loop)
        except ModuleNotFoundError as exc:
            if exc.name not in ("training", "training.policy"):
                raise
            _fail(f"policy {policy}: {exc} (StenoVLA-3D's training/policy.py is not in this checkout)")
        n = result["trials_per_procedure"]
        rates = ", ".join(f"{organ} {rate:.1f} %" for organ, rate in result["success"].items())
        typer.echo(f"robot-trial {policy} (sim, {n} trials per procedure): {rates} -> {out}, {metrics}")
        return
    from pipeline.runtime.hardware import CameraError, MotorDriverError
    from pipeline.runtime.loop import FrameLost

    out = out or Path("runs") / f"{policy}-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
    try:
        log = hardware_run(spec, out, p, dry_run)
    except (CameraError, MotorDriverError, FrameLost, KeyboardInterrupt) as exc:
        _fail(f"stopped: {exc or 'interrupted'} (log: {out / 'run.json'})")
    typer.echo(f"robot-trial {policy} (hardware{', dry run' if dry_run else ''}): {log['end']} -> {out}")


@app.command("build-backbone")
def build_backbone_command(
    data: Path = typer.Option(Path("data/endocausal"), help="dataset whose training texts the tokenizer learns"),
    out: Path = typer.Option(Path("models/qwen3vl-tiny"), help="model directory for from_pretrained (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Build the tiny offline Qwen3-VL backbone (train.tiny, random weights from train.seed) into OUT."""
    from pipeline.config import ParamsError, load_params
    from training.dataset import EndoCausalDataset
    from training.tiny_backbone import build_tiny_backbone, dataset_corpus

    try:
        p = load_params(params).train
    except ParamsError as exc:
        _fail(str(exc))
    corpus = dataset_corpus(EndoCausalDataset(data, "train", history=p.prompt.history), p.prompt.history)
    build_tiny_backbone(out, corpus, p.tiny, p.seed)
    typer.echo(f"tiny Qwen3-VL (d = {p.tiny.hidden_size}, {p.tiny.layers} layers) from {len(corpus)} texts -> {out}")


@app.command("pretrain-pointmap")
def pretrain_pointmap_command(
    data: Path = typer.Option(Path("data/endocausal"), help="the assembled dataset"),
    out: Path = typer.Option(Path("models/pointmap_encoder"), help="the frozen f_psi (replaced)"),
    metrics: Path = typer.Option(Path("metrics/pretrain_pointmap"), help="dvclive directory"),
    params: Path = PARAMS,
) -> None:
    """Pretrain the PointMap3D encoder f_psi by masked point-map reconstruction on the training clips."""
    from pipeline.config import ParamsError, load_params
    from training.pointmap_encoder import pretrain_pointmap

    try:
        summary = pretrain_pointmap(data, out, metrics, load_params(params).train)
    except (ParamsError, ValueError) as exc:
        _fail(str(exc))
    typer.echo(f"f_psi: {summary['clips']:.0f} clips, last-epoch L1 {summary['reconstruction_l1']:.4f} -> {out}")


@app.command("train")
def train_command(
    stage: int = typer.Option(..., min=1, max=2, help="1: new LoRA and modules; 2: continue from --init"),
    data: Path = typer.Option(Path("data/endocausal"), help="the assembled dataset"),
    pointmap: Path = typer.Option(None, help="stage 1: the pretrained f_psi directory"),
    init: Path = typer.Option(None, help="stage 2: the stage 1 checkpoint"),
    out: Path = typer.Option(..., help="checkpoint directory (replaced)"),
    metrics: Path = typer.Option(..., help="dvclive directory (losses for dvc metrics / dvc plots)"),
    params: Path = PARAMS,
) -> None:
    """Train StenoVLA-3D, stage 1 or 2 (SPEC §4 Training), on the training split."""
    from pipeline.config import ParamsError, load_params
    from training.train import train_stage

    try:
        means = train_stage(load_params(params).train, stage, data, out, metrics, encoder_dir=pointmap, init=init)
    except (ParamsError, ValueError) as exc:
        _fail(str(exc))
    losses = ", ".join(f"{name} {value:.4f}" for name, value in means.items())
    typer.echo(f"stage {stage}: last-epoch mean losses: {losses} -> {out}")


@bench_app.command("policy")
def bench_policy_command(
    checkpoint: Path = typer.Option(Path("models/stage2"), help="a StenoVLA-3D checkpoint (ignored with --full-size)"),
    full_size: bool = typer.Option(False, "--full-size", help="the 2B architecture (train.full_size), random weights"),
    dtype: str = typer.Option("bfloat16", help="--full-size: float32 | bfloat16 | float16"),
    device: str = typer.Option(None, help="auto | cpu | cuda[:n] (default: train.device)"),
    params: Path = PARAMS,
) -> None:
    """Seconds per decision (six fields, max_new_tokens forced, greedy) with and without the KV cache."""
    from pipeline.config import ParamsError, load_params
    from training.device import DTYPES, resolve_device
    from training.latency import bench_policy, full_size_policy
    from training.policy import StenoVLAPolicy

    try:
        p = load_params(params)
    except ParamsError as exc:
        _fail(str(exc))
    if dtype not in DTYPES:
        _fail(f"--dtype {dtype!r}: expected one of {', '.join(DTYPES)}")
    if device is not None:
        p = p.model_copy(update={"train": p.train.model_copy(update={"device": device})})
    if full_size:
        policy = full_size_policy(p, resolve_device(p.train.device), dtype)
        arch = p.train.full_size
        label = f"full-size Qwen3-VL (d = {arch.hidden_size}, {arch.layers} layers), random weights"
    elif not (checkpoint / "config.json").is_file():
        _fail(f"{checkpoint}: not a StenoVLA-3D checkpoint (train it, or pass --full-size)")
    else:
        policy = StenoVLAPolicy.from_checkpoint(checkpoint, p)
        label = f"{checkpoint} ({policy.model.spec.backbone.checkpoint})"
    for line in bench_policy(policy, p, label):
        typer.echo(line)


@app.command("evaluate")
def evaluate_command(
    checkpoint: Path = typer.Option(Path("models/stage2"), help="a trained StenoVLA-3D checkpoint directory"),
    root: Path = typer.Option(Path("data/endocausal"), "--dataset", help="the assembled dataset"),
    out: Path = typer.Option(Path("reports/evaluation/stenovla"), help="plots and predictions (replaced)"),
    metrics: Path = typer.Option(Path("metrics/evaluate_stenovla.json"), help="DVC metrics JSON"),
    params: Path = PARAMS,
) -> None:
    """Open-loop evaluation of StenoVLA-3D on the recorded episodes of evaluate.split: Semantic, Action, report."""
    from pipeline.config import ParamsError, load_params
    from pipeline.stages.evaluate import EvaluationError, evaluate, write_evaluation
    from training.policy import StenoVLAPolicy

    if not checkpoint.is_dir():
        _fail(f"--checkpoint {checkpoint}: no such directory (train it with dvc repro train_stage2)")
    try:
        p = load_params(params)
    except ParamsError as exc:
        _fail(str(exc))
    policy = StenoVLAPolicy.from_checkpoint(checkpoint, p)
    try:
        results = evaluate(policy, root, p.evaluate.split, history=policy.history)
    except EvaluationError as exc:
        _fail(str(exc))
    scores = write_evaluation(results, out, metrics, reasoning_trained=policy.model.spec.ablation.reasoning)
    semantic = "--" if scores["semantic"] is None else f"{scores['semantic']:.1f} %"
    typer.echo(
        f"evaluate {policy.name} ({p.evaluate.split.value}, {scores['episodes']} episodes, {scores['decisions']} "
        f"decisions): semantic {semantic}, action {scores['action']:.1f} %, "
        f"report {scores['report']:.1f} % -> {metrics}"
    )


@app.command("results")
def results_command(
    metrics: list[Path] = typer.Argument(..., help="metrics/robot_trial_<policy>.json, one per policy"),
    out: Path = typer.Option(Path("reports/table_i.md"), help="the Markdown table"),
) -> None:
    """Table I (Semantic, Action, Esophag., Colon., Avg.) of every policy, beside the paper's row."""
    from pipeline.stages.results import write_results

    try:
        typer.echo(write_results(metrics, out), nl=False)
    except ValueError as exc:
        _fail(str(exc))
