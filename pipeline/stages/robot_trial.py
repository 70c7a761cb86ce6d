"""``endocausal robot-trial``: closed-loop trials of a policy (SPEC §4, Inference / robot trial, Trial success).

Backend ``sim``: ``robot_trial.trials_per_procedure`` trials per organ (the paper: 36), each
in its own randomised phantom (opening shape, polyps, ulcers, curvature, texture) from a
random start pose, all drawn from ``robot_trial.seed``; the trials are deterministic. Each
is judged from the simulator's ground truth on the five criteria of SPEC §4:

1. ``lesions_detected``: every available polyp or ulcer (seen at least ``min_visible_px``
   large at a decision) is named in the reasoning at a decision where it is in view;
2. ``stenosis_kept_in_view``: the reasoning names the stenosis opening while it is in view,
   the policy confirms it (navigation state align_stenosis or later), and from then until the
   tip reaches the entry the opening is in view at every decision;
3. ``no_polyp_contact``: the tip never touches a polyp;
4. ``stop_in_normal_lumen``: the policy ends the episode with ``stop`` and ``completed`` with
   the tip past the stenosis's distal shoulder (the normal lumen);
5. ``report_correct``: the report (memory heads at 0.5, last valid opening shape) equals the
   truth: the available polyp / ulcer, the stenosis, the phantom's opening shape.

A failed trial's primary cause is the first, in this order, of the causes of its failed
criteria: ``detection`` (a lesion not named, the stenosis not identified), ``reasoning``
(completion claimed before the normal lumen, or the episode ended by malformed outputs),
``navigation`` (the stenosis lost from view, polyp contact, no stop within
``runtime.max_decisions``, an incomplete termination), ``reporting`` (a wrong report).

Outputs (OUT replaced in one rename)::

    OUT/<trial_id>.json   the trial: phantom, every decision with its ground truth, verdict, latency
    OUT/<trial_id>.mp4    the camera's view at 20 fps, with the decision overlaid
    OUT/table.md          the Table I row (Semantic and Action from the open-loop metrics, if given)
    METRICS               success per procedure (%), failures by cause, latency (DVC metrics)

Backend ``hardware``: one run on the lab robot (camera, motor driver, or ``--dry-run``),
logged the same way without a verdict: the operator judges success on the phantom.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from dataclasses import asdict, dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.config import Params
from pipeline.core.executor import map_episodes
from pipeline.core.video import VIDEO_FOURCC
from pipeline.phantom.anatomy import Anatomy
from pipeline.phantom.episode import RecordingSpec, phantom_simulator
from pipeline.phantom.render import STENOSIS, instance_table
from pipeline.pointmaps import load_estimator
from pipeline.rules.reasoning import named_instances
from pipeline.rules.report import EpisodeReport
from pipeline.runtime.geometry_worker import GeometryWorker
from pipeline.runtime.loop import DecisionRecord, EpisodeEnd, EpisodeResult, LoopSettings, run_episode
from pipeline.runtime.policy import Policy
from pipeline.runtime.sim_backend import FrameTruth, SimActuator, SimCamera
from schemas.atomic import atomic_path
from schemas.records import Intrinsics
from schemas.vocab import OPENING_SHAPE_CLASSES, InstanceClass, NavigationState, Organ

PROCEDURES = (Organ.ESOPHAGUS, Organ.COLON)
CRITERIA = ("lesions_detected", "stenosis_kept_in_view", "no_polyp_contact", "stop_in_normal_lumen", "report_correct")
_CONFIRMED = frozenset(NavigationState) - {NavigationState.EXPLORE_LUMEN}


class FailureCause(StrEnum):
    """Primary causes of a failed trial, in priority order."""

    DETECTION = "detection"
    REASONING = "reasoning"
    NAVIGATION = "navigation"
    REPORTING = "reporting"


class PolicyName(StrEnum):
    EXPERT = "expert"
    STENOVLA = "stenovla"


@dataclass(frozen=True)
class PolicySpec:
    """Which policy drives the trials: the rule-based expert, or StenoVLA-3D from a checkpoint."""

    name: PolicyName
    checkpoint: Path | None = None


@dataclass(frozen=True)
class Failure:
    criterion: str
    cause: FailureCause
    detail: str


@dataclass(frozen=True)
class Verdict:
    truth: EpisodeReport
    failures: tuple[Failure, ...]

    @property
    def success(self) -> bool:
        return not self.failures

    @property
    def primary_cause(self) -> FailureCause | None:
        causes = list(FailureCause)
        return min((f.cause for f in self.failures), key=causes.index, default=None)

    def as_dict(self) -> dict[str, Any]:
        failed = {f.criterion for f in self.failures}
        return {
            "success": self.success,
            "primary_cause": self.primary_cause.value if self.primary_cause else None,
            "criteria": {c: c not in failed for c in CRITERIA},
            "failures": [{"criterion": f.criterion, "cause": f.cause.value, "detail": f.detail} for f in self.failures],
            "truth_report": _report_dict(self.truth),
        }


def trial_specs(params: Params) -> list[RecordingSpec]:
    """Every trial's phantom: per organ, a seeded draw of opening shape, lesion counts and seed."""
    specs = []
    for organ_index, organ in enumerate(PROCEDURES):
        for i in range(params.robot_trial.trials_per_procedure):
            rng = np.random.default_rng([params.robot_trial.seed, organ_index, i])
            specs.append(
                RecordingSpec(
                    recording_id=f"trial-{organ.value}-{i:03d}",
                    organ=organ,
                    opening_shape=OPENING_SHAPE_CLASSES[int(rng.integers(len(OPENING_SHAPE_CLASSES)))],
                    n_polyps=int(rng.integers(0, params.phantom.max_polyps + 1)),
                    n_ulcers=int(rng.integers(0, params.phantom.max_ulcers + 1)),
                    seed=int(rng.integers(0, 2**31 - 1)),
                )
            )
    return specs


def judge_trial(result: EpisodeResult, truth: list[FrameTruth], anatomy: Anatomy, min_visible_px: int) -> Verdict:
    """The five criteria of SPEC §4 from the simulator's ground truth (see the module doc)."""
    at = {t.frame_index: t for t in truth}
    decisions = result.decisions
    named = [named_instances(d.reasoning or "") for d in decisions]

    def px(d: DecisionRecord, instance_id: int) -> int:
        return at[d.frame_index].pixels.get(instance_id, 0)

    failures: list[Failure] = []
    available: set[InstanceClass] = set()
    for info in instance_table(anatomy):
        if info.instance_class not in (InstanceClass.POLYP, InstanceClass.ULCER):
            continue
        if not any(px(d, info.instance_id) >= min_visible_px for d in decisions):
            continue
        available.add(info.instance_class)
        if not any(px(d, info.instance_id) and info.instance_class in n for d, n in zip(decisions, named)):
            detail = f"{info.instance_class.value} {info.index} was in view but never named"
            failures.append(Failure("lesions_detected", FailureCause.DETECTION, detail))

    stenosis = anatomy.stenosis
    confirmed = [d.step for d in decisions if d.navigation_state in _CONFIRMED]
    if not any(px(d, STENOSIS) and InstanceClass.STENOSIS in n for d, n in zip(decisions, named)):
        failures.append(Failure("stenosis_kept_in_view", FailureCause.DETECTION, "the opening was never named in view"))
    elif not confirmed:
        failures.append(Failure("stenosis_kept_in_view", FailureCause.DETECTION, "the stenosis was never confirmed"))
    else:
        lost = [
            d.step
            for d in decisions
            if d.step >= confirmed[0] and at[d.frame_index].s_mm < stenosis.entry_mm and not px(d, STENOSIS)
        ]
        if lost:
            detail = f"the opening was out of view before entry at steps {lost}"
            failures.append(Failure("stenosis_kept_in_view", FailureCause.NAVIGATION, detail))

    contact = [t.frame_index for t in truth if t.polyp_contact]
    if contact:
        detail = f"polyp contact in {len(contact)} frames from frame {contact[0]}"
        failures.append(Failure("no_polyp_contact", FailureCause.NAVIGATION, detail))

    s_end = truth[-1].s_mm
    if result.end is EpisodeEnd.COMPLETED and s_end < stenosis.normal_lumen_mm:
        detail = f"completed at s = {s_end:.1f} mm, before the normal lumen at {stenosis.normal_lumen_mm:.1f} mm"
        failures.append(Failure("stop_in_normal_lumen", FailureCause.REASONING, detail))
    elif result.end is EpisodeEnd.INVALID_OUTPUT:
        failures.append(Failure("stop_in_normal_lumen", FailureCause.REASONING, "ended by malformed outputs"))
    elif result.end is not EpisodeEnd.COMPLETED:
        detail = f"ended by {result.end.value} at s = {s_end:.1f} mm"
        failures.append(Failure("stop_in_normal_lumen", FailureCause.NAVIGATION, detail))

    expected = EpisodeReport(InstanceClass.POLYP in available, InstanceClass.ULCER in available, True, stenosis.shape)
    if result.report != expected:
        detail = f"reported {result.report.text()!r}, truth {expected.text()!r}"
        failures.append(Failure("report_correct", FailureCause.REPORTING, detail))
    return Verdict(expected, tuple(failures))


class TrialVideo:
    """A trial's frames as an mp4 (``mp4v``), the latest decision written on each."""

    def __init__(self, path: Path, fps: float, width: int, height: int):
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), fps, (width, height))
        if not self.writer.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot open an mp4 writer")

    def frame(self, frame_index: int, image: np.ndarray, decision: DecisionRecord | None) -> None:
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        if decision is not None:
            nav = decision.navigation_state.value if decision.navigation_state else "invalid"
            lines = (
                f"k={decision.step} f={frame_index} 3D {decision.reconstruction_state.value}",
                f"{nav} / {decision.executed_action.value}",
            )
            for row, text in enumerate(lines):
                org = (4, 12 + 12 * row)
                cv2.putText(bgr, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 2, cv2.LINE_AA)
                cv2.putText(bgr, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        self.writer.write(bgr)

    def close(self) -> None:
        self.writer.release()


def load_policy(spec: PolicySpec, camera: SimCamera | None, params: Params, trial_id: str) -> Policy:
    """The policy of a trial; the expert needs the simulator's ground truth (``camera``)."""
    if spec.name is PolicyName.EXPERT:
        if camera is None:
            raise ValueError("the expert policy reads the simulator's ground truth: it runs only with --backend sim")
        from pipeline.runtime.expert import ExpertPolicy

        return ExpertPolicy(camera, params, trial_id)
    if spec.checkpoint is None:
        raise ValueError("--policy stenovla needs --checkpoint DIR (a trained StenoVLA-3D checkpoint)")
    return _stenovla(spec.checkpoint, params)


_LOADED: dict[Path, Policy] = {}


def _stenovla(checkpoint: Path, params: Params) -> Policy:
    """StenoVLA-3D, loaded once per process (the loop resets its memory per episode)."""
    if checkpoint not in _LOADED:
        from training.policy import StenoVLAPolicy

        policy = StenoVLAPolicy.from_checkpoint(checkpoint, params)
        if policy.history > params.runtime.history:
            raise ValueError(
                f"{checkpoint}: the model's prompt shows {policy.history} past frames, "
                f"runtime.history gives {params.runtime.history}"
            )
        _LOADED[checkpoint] = policy
    return _LOADED[checkpoint]


def _worker(params: Params, intrinsics: Intrinsics, wait_decisions: int | None) -> GeometryWorker:
    g = params.runtime.geometry
    return GeometryWorker(
        load_estimator(params.pointmaps),
        intrinsics,
        g.views,
        params.pointmaps.frame_stride,
        g.min_decisions_between,
        wait_decisions,
    )


def _report_dict(report: EpisodeReport) -> dict[str, Any]:
    return {**asdict(report), "opening_shape": report.opening_shape.value}


def _latency(result: EpisodeResult) -> dict[str, list[float]]:
    return {
        "policy_s": [round(d.policy_seconds, 6) for d in result.decisions],
        "geometry_s": [round(s, 6) for s in result.geometry_seconds],
    }


def _run_log(result: EpisodeResult, truth: dict[int, FrameTruth] | None) -> dict[str, Any]:
    decisions = []
    for d in result.decisions:
        row = d.as_dict()
        if truth is not None:
            t = truth[d.frame_index]
            row["truth"] = {"s_mm": round(t.s_mm, 3), "pixels": {str(i): n for i, n in t.pixels.items()}}
        decisions.append(row)
    return {
        "end": result.end.value,
        "frames": result.frames,
        "report": _report_dict(result.report),
        "geometry_requests": [{"step": step, "frames": list(frames)} for step, frames in result.geometry_requests],
        "latency": _latency(result),
        "decisions": decisions,
    }


def _sim_trial(spec: RecordingSpec, policy: PolicySpec, params: Params, out_dir: Path) -> dict[str, Any]:
    """Run and judge one simulated trial; write its log and video; return its summary."""
    sim = phantom_simulator(spec, params, np.random.default_rng(spec.seed), noise_seed=spec.seed)
    camera, actuator, start = SimCamera(sim), SimActuator(sim), sim.state
    c = sim.scene.camera
    worker = _worker(params, Intrinsics(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy), params.runtime.geometry.sim_wait_decisions)
    video = TrialVideo(out_dir / f"{spec.recording_id}.mp4", params.sample.fps, c.width, c.height)
    try:
        result = run_episode(
            camera,
            actuator,
            load_policy(policy, camera, params, spec.recording_id),
            worker,
            LoopSettings.from_params(params),
            on_frame=video.frame,
        )
    finally:
        video.close()
    verdict = judge_trial(result, camera.truth, sim.anatomy, params.robot_trial.min_visible_px)
    log = {
        "trial_id": spec.recording_id,
        "organ": spec.organ.value,
        "policy": policy.name.value,
        "phantom": {
            "seed": spec.seed,
            "opening_shape": spec.opening_shape.value,
            "polyps": spec.n_polyps,
            "ulcers": spec.n_ulcers,
            "start": asdict(start),
            "stenosis_mm": {"entry": sim.anatomy.stenosis.entry_mm, "exit": sim.anatomy.stenosis.exit_mm},
        },
        **verdict.as_dict(),
        **_run_log(result, {t.frame_index: t for t in camera.truth}),
    }
    with atomic_path(out_dir / f"{spec.recording_id}.json") as tmp:
        tmp.write_text(json.dumps(log, indent=1) + "\n")
    return {
        "trial_id": spec.recording_id,
        "organ": spec.organ.value,
        "success": verdict.success,
        "primary_cause": verdict.primary_cause.value if verdict.primary_cause else None,
        **_latency(result),
    }


def _mean_std(values: list[float]) -> dict[str, float | int | None]:
    return {
        "mean": round(float(np.mean(values)), 4) if values else None,
        "std": round(float(np.std(values)), 4) if values else None,
        "n": len(values),
    }


def trial_metrics(policy: PolicyName, trials: list[dict[str, Any]], open_loop: dict[str, Any] | None) -> dict[str, Any]:
    """Success per procedure (%), failures by primary cause, latency, and the Table I row."""
    success, failures = {}, {}
    for organ in PROCEDURES:
        of_organ = [t for t in trials if t["organ"] == organ.value]
        success[organ.value] = round(100 * sum(t["success"] for t in of_organ) / len(of_organ), 2)
        causes = Counter(t["primary_cause"] for t in of_organ if t["primary_cause"])
        failures[organ.value] = {c.value: causes[c.value] for c in FailureCause}
    row: dict[str, float | None] = {
        "semantic": open_loop["semantic"] if open_loop else None,
        "action": open_loop["action"] if open_loop else None,
        "esophag": success[Organ.ESOPHAGUS.value],
        "colon": success[Organ.COLON.value],
    }
    scored = [v for v in row.values() if v is not None]
    row["avg"] = round(sum(scored) / len(scored), 2)  # the paper's unweighted mean of the reported metrics
    return {
        "policy": policy.value,
        "trials_per_procedure": len(trials) // len(PROCEDURES),
        "success": success,
        "failures": failures,
        "table_i": row,
        "latency_s": {
            "policy": _mean_std([s for t in trials for s in t["policy_s"]]),
            "geometry": _mean_std([s for t in trials for s in t["geometry_s"]]),
        },
    }


def table_markdown(metrics: dict[str, Any]) -> str:
    """The Table I row of the paper's form: Semantic, Action, Esophag., Colon., Avg. (%)."""
    row = metrics["table_i"]

    def cell(value: float | None) -> str:
        return "--" if value is None else f"{value:.1f}"

    n = metrics["trials_per_procedure"]
    return (
        f"| Policy | Semantic | Action | Esophag. | Colon. | Avg. |\n"
        f"|---|---|---|---|---|---|\n"
        f"| {metrics['policy']} | {cell(row['semantic'])} | {cell(row['action'])} | {cell(row['esophag'])} "
        f"| {cell(row['colon'])} | {cell(row['avg'])} |\n\n"
        f"Esophag. and Colon.: closed-loop success (%) over {n} simulated trials per procedure; "
        f"Semantic and Action: open-loop scores on the recorded test episodes ('--': not evaluated).\n"
    )


def robot_trial(
    policy: PolicySpec, out_dir: Path, metrics_path: Path, params: Params, open_loop: Path | None = None
) -> dict[str, Any]:
    """Run every simulated trial (in parallel, as ``executor`` says); write logs, videos, table and metrics."""
    loop_metrics = json.loads(open_loop.read_text()) if open_loop is not None else None
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        run = functools.partial(_sim_trial, policy=policy, params=params, out_dir=tmp)
        trials = list(map_episodes(run, trial_specs(params), params.executor, desc="robot-trial"))
        metrics = trial_metrics(policy.name, trials, loop_metrics)
        (tmp / "table.md").write_text(table_markdown(metrics))
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(metrics_path) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def hardware_run(policy: PolicySpec, out_dir: Path, params: Params, dry_run: bool) -> dict[str, Any]:
    """One episode on the lab robot; OUT/run.json (decisions, report, driver transcript) and
    OUT/run.mp4 are written whatever happens, the error included."""
    from pipeline.runtime.hardware import HardwareCamera, MotorDriver

    hw = params.runtime.hardware
    out_dir.mkdir(parents=True, exist_ok=True)
    log: dict[str, Any] = {"policy": policy.name.value, "dry_run": dry_run, "camera": hw.camera, "port": hw.port}
    worker = camera = video = driver = None
    try:
        agent = load_policy(policy, None, params, "hardware")
        worker = _worker(params, Intrinsics(fx=hw.fx, fy=hw.fy, cx=hw.cx, cy=hw.cy), None)
        camera = HardwareCamera(hw.camera, hw.width, hw.height, params.ingest.fps, hw.frame_timeout_s)
        video = TrialVideo(out_dir / "run.mp4", params.ingest.fps, hw.width, hw.height)
        driver = MotorDriver.open(hw, dry_run)
        result = run_episode(camera, driver, agent, worker, LoopSettings.from_params(params), on_frame=video.frame)
        log.update(_run_log(result, None))
    except BaseException as exc:
        log["error"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        for part in (worker, video, camera):
            if part is not None:
                part.close()
        if driver is not None:
            driver.close()
            log["emergency_stop"] = driver.halted
            log["transcript"] = driver.transcript
        with atomic_path(out_dir / "run.json") as tmp:
            tmp.write_text(json.dumps(log, indent=1) + "\n")
    return log
