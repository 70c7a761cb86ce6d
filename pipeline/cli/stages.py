"""One ``endocausal`` subcommand per DVC stage: parse the paths ``dvc.yaml`` passes, run the stage.

Each command reads its numbers from ``--params`` (the file DVC tracks), so ``dvc exp run -S
key=value`` changes what the stage does without touching ``dvc.yaml``. Paths have no
defaults: ``dvc.yaml`` is the one place that names them.
"""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cli.app import PARAMS, app, fail
from schemas.errors import EndoCausalError
from schemas.vocab import PolicyName, TrainedPolicy, TrialBackend

PANEL = "Stages (one per DVC stage)"


def _path(help_text: str, *names: str) -> Path:
    return typer.Option(..., *names, help=help_text)


@app.command(rich_help_panel=PANEL)
def sample(
    out: Path = _path("raw recordings, in the lab layout"),
    annotations: Path = _path("reviewed CVAT XML, one per recording"),
    groundtruth: Path = _path("simulator ground truth, kept apart"),
    params: Path = PARAMS,
) -> None:
    """Simulate phantom recordings (the embedded sample data)."""
    from pipeline.config import load_params
    from pipeline.stages.sample import write_sample

    write_sample(load_params(params), out, annotations, groundtruth)


@app.command(rich_help_panel=PANEL)
def ingest(
    raw: Path = _path("raw recordings, one directory each"),
    out: Path = _path("output directory (replaced atomically)"),
    params: Path = PARAMS,
) -> None:
    """Validate raw recordings, checksum them and write manifest, recordings and frames tables."""
    from pipeline.config import load_params
    from pipeline.stages.ingest import ingest as run_ingest

    p = load_params(params)
    typer.echo(str(run_ingest(raw, out, p.ingest, p.executor)))


@app.command(rich_help_panel=PANEL)
def propose(
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    raw: Path = _path("raw recordings"),
    out: Path = _path("proposals table"),
    params: Path = PARAMS,
) -> None:
    """Propose instance masks for every recording (SAM 3 or the classical proposer)."""
    from pipeline.config import load_params
    from pipeline.stages.propose import propose as run_propose

    p = load_params(params)
    n = run_propose(ingest_dir / "recordings.parquet", raw, out, p.propose, p.executor)
    typer.echo(f"propose ({p.propose.backend.value}): {n} proposals -> {out}")


@app.command("export-review", rich_help_panel=PANEL)
def export_review(
    proposals: Path = _path("proposals table"),
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    raw: Path = _path("raw recordings (frames for Label Studio)"),
    out: Path = _path("review tasks, one folder per tool"),
    params: Path = PARAMS,
) -> None:
    """Export proposals as review tasks (CVAT for video, COCO, Label Studio)."""
    from pipeline.config import load_params
    from pipeline.stages.export_review import export_review as run_export

    n = run_export(proposals, ingest_dir, raw, out, load_params(params).review_export)
    typer.echo(f"export-review: {n} recordings -> {out}")


@app.command("review-import", rich_help_panel=PANEL)
def review_import(
    reviewed: Path = typer.Option(None, help="reviewed files (default: params review.dir)"),
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    proposals: Path = _path("proposals table"),
    out: Path = _path("reviewed instances, events, the recordings kept and left out, and the report"),
    lenient: bool = typer.Option(None, "--lenient/--strict", help="quarantine bad elements (default: params)"),
    params: Path = PARAMS,
) -> None:
    """Import the annotators' reviewed files and match them to the proposals."""
    from pipeline.config import load_params
    from pipeline.stages.review_import import review_import as run_import

    review = load_params(params).review
    if lenient is not None:
        review = review.model_copy(update={"lenient": lenient})
    typer.echo(str(run_import(reviewed or Path(review.dir), ingest_dir, proposals, out, review)))


@app.command(rich_help_panel=PANEL)
def hulls(
    instances: Path = _path("reviewed instances table"),
    out: Path = _path("convex hulls table"),
    params: Path = PARAMS,
) -> None:
    """Convex hull, centroid, area and bounding box of every reviewed instance."""
    from pipeline.config import load_params
    from pipeline.stages.hulls import hulls as run_hulls

    typer.echo(f"{run_hulls(instances, out, load_params(params).executor)} -> {out}")


@app.command(rich_help_panel=PANEL)
def labels(
    hulls: Path = _path("convex hulls of the reviewed instances"),
    review: Path = _path("review-import outputs (events, instances)"),
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    out: Path = _path("folder of decisions.parquet and episodes.parquet"),
    params: Path = PARAMS,
) -> None:
    """Label every episode: navigation states, actions, reconstruction, safety, memory, reasoning."""
    from pipeline.config import load_params
    from pipeline.stages.labels import label

    p = load_params(params)
    episodes, decisions = label(hulls, review, ingest_dir, out, p.labels, p.executor)
    typer.echo(f"labels: {episodes} episodes, {decisions} decision steps -> {out}")


@app.command(rich_help_panel=PANEL)
def split(
    recordings: Path = _path("the reviewed recordings table (review-import's, without those left out)"),
    decisions: Path = _path("decisions table"),
    out: Path = _path("folder of assignments.parquet and decisions.parquet"),
    params: Path = PARAMS,
) -> None:
    """Assign each recording to train, val or test (stratified by organ) and check for leakage."""
    from pipeline.config import load_params
    from pipeline.stages.split import split as run_split

    typer.echo(str(run_split(recordings, decisions, out, load_params(params).split)))


@app.command(rich_help_panel=PANEL)
def augment(
    assignments: Path = _path("split assignments table"),
    hulls: Path = _path("convex hulls of the reviewed instances"),
    review: Path = _path("review-import outputs (events, instances)"),
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    raw: Path = _path("raw recordings (frames, when augment.write_frames)"),
    out: Path = _path("folder of variants, decisions and episodes tables"),
    params: Path = PARAMS,
) -> None:
    """Seeded, relabelled augmented variants of every training recording (SPEC 3.15)."""
    from pipeline.config import load_params
    from pipeline.stages.augment import augment as run_augment

    p = load_params(params)
    summary = run_augment(assignments, hulls, review, ingest_dir, raw, out, p.augment, p.labels, p.executor)
    typer.echo(f"{summary} -> {out}")


pointmaps_app = typer.Typer(help="Point maps of the reconstruction-active frames (SPEC 3.16), and their depth error.")
app.add_typer(pointmaps_app, name="pointmaps", rich_help_panel=PANEL)


@pointmaps_app.callback(invoke_without_command=True)
def pointmaps(
    ctx: typer.Context,
    decisions: Path = typer.Option(None, help="decisions table (required without a subcommand)"),
    ingest_dir: Path = typer.Option(None, "--ingest", help="ingest outputs"),
    raw: Path = typer.Option(None, help="raw recordings"),
    out: Path = typer.Option(None, help="one .npy per episode and index.parquet (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Write the [X, Y, Z, M] maps of every original episode's reconstruction-active frames."""
    if ctx.invoked_subcommand is not None:
        return
    missing = [
        f"--{name}"
        for name, v in (("decisions", decisions), ("ingest", ingest_dir), ("raw", raw), ("out", out))
        if v is None
    ]
    if missing:
        fail(f"pointmaps needs {', '.join(missing)}")
    from pipeline.config import load_params
    from pipeline.stages.pointmaps import pointmaps as run_pointmaps

    p = load_params(params)
    views = run_pointmaps(decisions, ingest_dir, raw, out, p.pointmaps, p.executor)
    typer.echo(f"pointmaps ({p.pointmaps.backend}): {views} views -> {out}")


@app.command(rich_help_panel=PANEL)
def assemble(
    ingest_dir: Path = _path("ingest outputs", "--ingest"),
    raw: Path = _path("raw recordings (the frames)"),
    review: Path = _path("review-import outputs (events, instances)"),
    labels: Path = _path("labels outputs (hulls, episodes)"),
    split_dir: Path = _path("split outputs", "--split"),
    augment_dir: Path = _path("augment outputs", "--augment"),
    pointmaps_dir: Path = _path("point maps and their index", "--pointmaps"),
    proposals_dir: Path = _path("propose outputs (proposals table)", "--proposals"),
    out: Path = _path("the dataset folder (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Assemble the released dataset: tables, frames, point maps, meta, plots and dataset card."""
    from pipeline.config import load_params
    from pipeline.stages.assemble import Inputs
    from pipeline.stages.assemble import assemble as run_assemble

    inputs = Inputs(ingest_dir, raw, review, labels, split_dir, augment_dir, pointmaps_dir, proposals_dir)
    info = run_assemble(inputs, out, load_params(params))
    counts = info["counts"]
    typer.echo(
        f"assemble {info['version']}: {counts['episodes']['original']} + {counts['episodes']['augmented']} episodes, "
        f"{sum(counts['decisions'].values())} decisions, {counts['frames']} frames -> {out}"
    )


@app.command("export-lerobot", rich_help_panel=PANEL)
def export_lerobot(
    root: Path = _path("the assembled dataset", "--dataset"),
    out: Path = _path("the LeRobot v3.0 dataset folder (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Export the assembled dataset in the LeRobotDataset v3.0 layout (one frame per stride decision)."""
    from pipeline.config import load_params
    from pipeline.stages.export_lerobot import export_lerobot as run_export

    loaded = load_params(params)
    info = run_export(root, out, loaded.lerobot, loaded.ingest.fps, loaded.labels.stride)
    typer.echo(
        f"export-lerobot {info['codebase_version']}: {info['total_episodes']} episodes, "
        f"{info['total_frames']} frames at {info['fps']:g} fps -> {out}"
    )


@app.command(rich_help_panel=PANEL)
def audit(
    dataset: Path = typer.Argument(..., help="the assembled dataset"),
    raw: Path = _path("raw recordings (manifest paths are relative to it)"),
    out: Path = typer.Option(
        None, help="report.html, violations.json and summary.json (default: <dataset>.audit beside the dataset)"
    ),
    params: Path = PARAMS,
) -> None:
    """Re-verify a built dataset; exits non-zero listing each violation, and writes the audit report."""
    from pipeline.config import load_params
    from pipeline.stages.audit import audit as run_audit

    p = load_params(params)
    result, report = run_audit(dataset, raw, out, p)
    checked = ", ".join(f"{n} {what}" for what, n in result.checked.items())
    if result.passed:
        typer.echo(f"audit passed: {dataset} ({checked}) -> {report}")
        return
    for violation in result.violations[: p.audit.listed]:
        typer.echo(str(violation), err=True)
    more = len(result.violations) - p.audit.listed
    if more > 0:
        typer.echo(f"... and {more} more in {report.parent / 'violations.json'}", err=True)
    fail(f"audit failed: {len(result.violations)} violation(s) in {dataset} -> {report}")


@app.command("robot-trial", rich_help_panel=PANEL)
def robot_trial(
    policy: PolicyName = typer.Option(
        PolicyName.EXPERT,
        help="who drives: the rule-based expert, StenoVLA-3D, the EndoVLA* baseline, or a reference (forward, random)",
    ),
    backend: TrialBackend = typer.Option(TrialBackend.SIM, help="the phantom simulator or the lab robot"),
    checkpoint: Path = typer.Option(None, help="the trained policy's checkpoint directory (stenovla, endovla)"),
    out: Path = typer.Option(None, help="logs and videos (sim: required; hardware: default runs/<policy>-<time>)"),
    metrics: Path = typer.Option(None, help="sim: DVC metrics JSON (required with --backend sim)"),
    open_loop: Path = typer.Option(None, help="sim: open-loop evaluation metrics (semantic, action) for Table I"),
    dry_run: bool = typer.Option(False, "--dry-run", help="hardware: log the motor commands, open no serial port"),
    params: Path = PARAMS,
) -> None:
    """Closed-loop trials: simulated (success by the five criteria) or one run on the lab robot."""
    from pipeline.config import load_params
    from pipeline.stages.robot_trial import hardware_run, policy_spec
    from pipeline.stages.robot_trial import robot_trial as run_trials

    if policy is PolicyName.EXPERT and backend is TrialBackend.HARDWARE:
        fail("the expert policy reads the simulator's ground truth: use --backend sim")
    if open_loop is not None and not open_loop.is_file():
        fail(f"--open-loop {open_loop}: no such file")
    p = load_params(params)
    spec = policy_spec(policy, checkpoint, p)
    if backend is TrialBackend.SIM:
        if out is None or metrics is None:
            fail("--backend sim needs --out DIR and --metrics FILE")
        result = run_trials(spec, out, metrics, p, open_loop)
        for trial_set in ("seen", "unseen"):
            m = result[trial_set]
            rates = ", ".join(f"{organ} {rate:.1f} %" for organ, rate in m["success"].items() if rate is not None)
            typer.echo(
                f"robot-trial {policy} (sim, {trial_set}, {m['trials_per_procedure']} per procedure): {rates or '--'}"
            )
        typer.echo(f"-> {out}, {metrics}")
        return
    from datetime import UTC, datetime

    out = out or Path("runs") / f"{policy}-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
    try:
        log = hardware_run(spec, out, p, dry_run)
    except (EndoCausalError, KeyboardInterrupt) as exc:  # camera, motor driver, lost frames: name the log
        fail(f"stopped: {exc or 'interrupted'} (log: {out / 'run.json'})")
    typer.echo(f"robot-trial {policy} (hardware{', dry run' if dry_run else ''}): {log['end']} -> {out}")


@app.command("zero-shot", rich_help_panel=PANEL)
def zero_shot(
    policy: PolicyName = typer.Option(PolicyName.STENOVLA, help="the policy, unchanged (the expert: trials only)"),
    checkpoint: Path = typer.Option(None, help="the trained policy's checkpoint directory (stenovla, endovla)"),
    root: Path = _path("the assembled dataset (its test split's recordings are re-simulated)", "--dataset"),
    out: Path = _path("per shift: open-loop report and trial logs; the shifts' image grid (replaced)"),
    table: Path = _path("the zero-shot table (Markdown)"),
    metrics: Path = _path("DVC metrics JSON"),
    params: Path = PARAMS,
) -> None:
    """Zero-shot domain shifts (texture, view, deformation, reflection): open loop on the test recordings
    re-simulated under each, and closed-loop trials under each (the paper's Table III)."""
    from pipeline.config import load_params
    from pipeline.stages.robot_trial import policy_spec
    from pipeline.stages.zero_shot import zero_shot as run_zero_shot

    p = load_params(params)
    result = run_zero_shot(policy_spec(policy, checkpoint, p), root, out, table, metrics, p)
    for shift, m in result["shifts"].items():
        cells = ", ".join(f"{k} {'--' if v is None else f'{v:.1f}'}" for k, v in m["row"].items())
        typer.echo(f"zero-shot {policy} {shift}: {cells}")
    typer.echo(f"-> {out}, {table}, {metrics}")


@app.command("build-backbone", rich_help_panel=PANEL)
def build_backbone(
    data: Path = _path("dataset whose training texts the tokenizer learns"),
    out: Path = _path("model directory for from_pretrained (replaced)"),
    params: Path = PARAMS,
) -> None:
    """Build the tiny offline Qwen3-VL backbone (train.tiny, random weights from train.seed) into OUT."""
    from pipeline.config import load_params
    from pipeline.stages.build_backbone import build_backbone as run_build

    typer.echo(run_build(data, out, load_params(params).train))


@app.command("pretrain-pointmap", rich_help_panel=PANEL)
def pretrain_pointmap(
    data: Path = _path("the assembled dataset"),
    out: Path = _path("the frozen f_psi (replaced)"),
    metrics: Path = _path("dvclive directory"),
    params: Path = PARAMS,
) -> None:
    """Pretrain the PointMap3D encoder f_psi by masked point-map reconstruction on the training clips."""
    from pipeline.config import load_params
    from pipeline.stages.pretrain_pointmap import pretrain_pointmap as run_pretrain

    summary = run_pretrain(data, out, metrics, load_params(params).train)
    typer.echo(f"f_psi: {summary['clips']:.0f} clips, last-epoch L1 {summary['reconstruction_l1']:.4f} -> {out}")


@app.command(rich_help_panel=PANEL)
def train(
    stage: int = typer.Option(..., min=1, max=2, help="1: new LoRA and modules; 2: continue from --init"),
    data: Path = _path("the assembled dataset"),
    pointmap: Path = typer.Option(None, help="stage 1: the pretrained f_psi directory"),
    init: Path = typer.Option(None, help="stage 2: the stage 1 checkpoint"),
    out: Path = _path("checkpoint directory (replaced)"),
    metrics: Path = _path("dvclive directory (losses for dvc metrics / dvc plots)"),
    frame_cache: Path = typer.Option(
        Path("build/frame-cache"), help="where the loader's frame cache is built once and reused (git-ignored)"
    ),
    model: TrainedPolicy = typer.Option(
        TrainedPolicy.STENOVLA, help="stenovla: the switches of train.ablation; endovla: the baseline's, train.endovla"
    ),
    params: Path = PARAMS,
) -> None:
    """Train StenoVLA-3D (or the EndoVLA* baseline), stage 1 or 2 (SPEC §4 Training), on the training split."""
    from pipeline.config import load_params
    from pipeline.stages.train import train as run_train

    p = load_params(params).train
    if model is TrainedPolicy.ENDOVLA:
        p = p.model_copy(update={"ablation": p.endovla})
    means = run_train(stage, data, out, metrics, p, pointmap=pointmap, init=init, frame_cache=frame_cache)
    losses = ", ".join(f"{name} {value:.4f}" for name, value in means.items())
    typer.echo(f"stage {stage}: last-epoch mean losses: {losses} -> {out}")


@app.command("train-continuous", rich_help_panel=PANEL)
def train_continuous(
    data: Path = _path("the assembled dataset"),
    out: Path = _path("checkpoint directory (replaced)"),
    metrics: Path = _path("DVC metrics JSON"),
    params: Path = PARAMS,
) -> None:
    """Train the continuous-action baseline (a CNN regressing the motor command; the paper's pi0.5 row)."""
    from pipeline.config import load_params
    from pipeline.stages.train_continuous import train_continuous_stage

    m = train_continuous_stage(data, out, metrics, load_params(params).train)
    split = m["tau_split"]
    typer.echo(
        f"continuous baseline: last-epoch MSE {m['loss']['mse']:.4f}, deadband tau {m['tau']} "
        f"(chosen on {split}: action {m[f'{split}_action']:.1f} %) -> {out}"
    )


@app.command(rich_help_panel=PANEL)
def evaluate(
    checkpoint: Path = _path("a trained StenoVLA-3D checkpoint directory"),
    root: Path = _path("the assembled dataset", "--dataset"),
    out: Path = _path("plots and predictions (replaced)"),
    metrics: Path = _path("DVC metrics JSON"),
    params: Path = PARAMS,
) -> None:
    """Open-loop evaluation of StenoVLA-3D on the recorded episodes of evaluate.split: Semantic, Action, report."""
    from pipeline.config import load_params
    from pipeline.stages.evaluate import evaluate_checkpoint

    p = load_params(params)
    name, scores = evaluate_checkpoint(checkpoint, root, out, metrics, p.train, p.evaluate)
    _echo_scores(name, scores, p.evaluate.split.value, metrics)


@app.command("evaluate-continuous", rich_help_panel=PANEL)
def evaluate_continuous(
    checkpoint: Path = _path("a continuous-baseline checkpoint directory (train-continuous)"),
    root: Path = _path("the assembled dataset", "--dataset"),
    out: Path = _path("plots and predictions (replaced)"),
    metrics: Path = _path("DVC metrics JSON"),
    params: Path = PARAMS,
) -> None:
    """Open-loop evaluation of the continuous baseline on the recorded episodes of evaluate.split: Action."""
    from pipeline.config import load_params
    from pipeline.stages.evaluate_continuous import evaluate_continuous_checkpoint

    p = load_params(params)
    name, scores = evaluate_continuous_checkpoint(checkpoint, root, out, metrics, p.evaluate)
    _echo_scores(name, scores, p.evaluate.split.value, metrics)


def _echo_scores(name: str, scores: dict, split: str, metrics: Path) -> None:
    semantic = "--" if scores["semantic"] is None else f"{scores['semantic']:.1f} %"
    typer.echo(
        f"evaluate {name} ({split}, {scores['episodes']} episodes, {scores['decisions']} "
        f"decisions): semantic {semantic}, action {scores['action']:.1f} %, "
        f"report {scores['report']:.1f} % -> {metrics}"
    )
    base = scores["baselines"]
    per_class = ", ".join(
        f"{c} {v:.0f} % (majority {base['majority_report_per_class'][c]:.0f})"
        for c, v in scores["report_per_class"].items()
    )
    typer.echo(
        f"  against answers that ignore the input: action {scores['action']:.1f} vs always-forward "
        f"{base['always_forward_action']:.1f} %, navigation state {scores['navigation_state']:.1f} vs majority "
        f"{base['majority_navigation_state']:.1f} %; report per class {per_class}"
    )
    if scores.get("observation_target"):
        named = scores["observation_target"]
        per_target = ", ".join(f"{t} {v:.0f} %" for t, v in named["per_target"].items())
        typer.echo(
            f"  sees which opening is in view? the observation names the label's target in "
            f"{named['accuracy']:.1f} % (majority {base['majority_observation_target']:.1f}; {per_target})"
        )
    if "frame_reading" in scores:
        reading = scores["frame_reading"]
        typer.echo(
            f"  reads its frames? LM loss {reading['lm_loss_own_frames']:.4f} with its own, "
            f"{reading['lm_loss_shuffled_frames']:.4f} with them shuffled ({reading['decisions']} decisions)"
        )


@app.command(rich_help_panel=PANEL)
def results(
    metrics: list[Path] = typer.Argument(..., help="metrics/robot_trial_<policy>.json, one per policy"),
    out: Path = _path("the Markdown table"),
    open_loop: list[str] = typer.Option(
        [], "--open-loop", help="NAME=metrics/evaluate_<policy>.json: a policy scored open loop only (repeatable)"
    ),
    ablation_out: Path = typer.Option(None, help="also the ablation table of the trained policies' settings"),
) -> None:
    """Table I (Semantic, Action, Esophag., Colon., Avg.) of every policy, beside the paper's rows."""
    from pipeline.stages.results import write_results

    named = {}
    for item in open_loop:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            fail(f"--open-loop {item!r}: expected NAME=PATH")
        named[name] = Path(path)
    typer.echo(write_results(metrics, out, named, ablation_out), nl=False)
