"""``endocausal robot-trial``: closed-loop trials of a policy (SPEC §4, Inference / robot trial, Trial success).

Backend ``sim`` (SPEC §4, Trial protocol): the ``seen`` trials, ``robot_trial.trials_per_procedure``
per organ (the paper: 36) on the phantoms the sample's recordings were collected in, and the
``unseen`` ones, ``robot_trial.unseen_trials_per_procedure`` per organ on phantoms the sample
never used; each from its phantom's entrance pose with its own motion seed, all drawn from
``robot_trial.seed``, so the trials are deterministic (``pipeline.evaluation.trials``). Each is
judged on the five criteria of SPEC §4.

Outputs (OUT replaced in one rename)::

    OUT/<trial_id>.json   the trial: phantom, every decision with its ground truth, verdict, latency
    OUT/<trial_id>.mp4    the camera's view at 20 fps, with the decision overlaid
    OUT/table.md          the Table I row (seen; Semantic and Action from the open-loop metrics, if
                          given), the generalisation row (unseen) and the failures by cause of each set
    METRICS               per set: success per procedure (%), failures by cause; latency (DVC metrics)

Backend ``hardware``: one run on the lab robot (camera, motor driver, or ``--dry-run``),
logged the same way without a verdict: the operator judges success on the phantom.
"""

from __future__ import annotations

import functools
import json
import os
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.config import Params
from pipeline.core.executor import map_episodes
from pipeline.core.video import VIDEO_FOURCC
from pipeline.evaluation.table_i import trial_table
from pipeline.evaluation.trials import TrialError, TrialSpec, judge_trial, report_dict, trial_metrics, trial_specs
from pipeline.phantom.camera import TipState
from pipeline.phantom.episode import phantom_simulator
from pipeline.phantom.shifts import shifted_params
from pipeline.phantom.simulator import PhantomSimulator
from pipeline.pointmaps import load_estimator
from pipeline.runtime.geometry_worker import GeometryWorker
from pipeline.runtime.lockstep import DecideBatch, lockstep
from pipeline.runtime.loop import DecisionRecord, EpisodeResult, LoopSettings, episode, run_episode
from pipeline.runtime.policy import BatchPolicy, Policy
from pipeline.runtime.sim_backend import FrameTruth, SimActuator, SimCamera
from schemas.atomic import atomic_path
from schemas.records import Intrinsics
from schemas.vocab import TRAINED_POLICIES, PolicyName
from training.spec import read_spec


@dataclass(frozen=True)
class PolicySpec:
    """Which policy drives the trials: the rule-based expert, a reference policy, or a trained one
    (StenoVLA-3D, the EndoVLA* baseline) from a checkpoint."""

    name: PolicyName
    checkpoint: Path | None = None


def policy_spec(name: PolicyName, checkpoint: Path | None, params: Params) -> PolicySpec:
    """The policy ``name`` checked against its checkpoint: a trained policy needs the checkpoint's
    directory, and the EndoVLA* baseline's must have been trained with ``train.endovla``'s
    switches (no geometry fusion, no memory), so a StenoVLA-3D checkpoint is not scored as it."""
    if name not in TRAINED_POLICIES:
        return PolicySpec(name, checkpoint)
    if checkpoint is None or not checkpoint.is_dir():
        raise TrialError(f"--policy {name} needs --checkpoint DIR of a trained checkpoint (got {checkpoint})")
    if name is PolicyName.ENDOVLA:
        trained = read_spec(checkpoint).ablation
        if trained != params.train.endovla:
            raise TrialError(
                f"{checkpoint}: trained with the switches {trained.model_dump()}, not the EndoVLA* baseline's "
                f"train.endovla {params.train.endovla.model_dump()}"
            )
    return PolicySpec(name, checkpoint)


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
            raise TrialError("the expert policy reads the simulator's ground truth: it runs only with --backend sim")
        from pipeline.runtime.expert import ExpertPolicy

        return ExpertPolicy(camera, params, trial_id)
    if spec.name is PolicyName.FORWARD:
        from pipeline.runtime.reference import ForwardPolicy

        return ForwardPolicy(params)
    if spec.name is PolicyName.RANDOM:
        from pipeline.runtime.reference import RandomPolicy

        return RandomPolicy(params, trial_id)
    if spec.checkpoint is None:
        raise TrialError(f"--policy {spec.name} needs --checkpoint DIR (a trained checkpoint)")
    return _stenovla(spec.checkpoint, params)


_LOADED: dict[Path, Policy] = {}


def _stenovla(checkpoint: Path, params: Params) -> Policy:
    """StenoVLA-3D, loaded once per process (the loop resets its memory per episode). Each
    trial process gets its share of the cores for torch, so parallel trials do not
    oversubscribe them."""
    if checkpoint not in _LOADED:
        import torch

        from training.policy import StenoVLAPolicy

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // params.executor.workers))

        policy = StenoVLAPolicy.from_checkpoint(checkpoint, params.train)
        if policy.history > params.runtime.history:
            raise TrialError(
                f"{checkpoint}: the model's prompt shows {policy.history} past frames, "
                f"runtime.history gives {params.runtime.history}"
            )
        _LOADED[checkpoint] = policy
    return _LOADED[checkpoint]


def _worker(params: Params, intrinsics: Intrinsics, hardware_timing: bool) -> GeometryWorker:
    return GeometryWorker(load_estimator(params.pointmaps), intrinsics, params.labels.geometry, hardware_timing)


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
        "report": report_dict(result.report),
        "geometry_requests": [{"step": step, "frames": list(frames)} for step, frames in result.geometry_requests],
        "latency": _latency(result),
        "decisions": decisions,
    }


@dataclass
class _SimTrial:
    """One simulated trial's simulator (and the tip's start pose), camera, geometry worker, video
    and the folder of its log and video."""

    trial: TrialSpec
    sim: PhantomSimulator
    start: TipState
    camera: SimCamera
    worker: GeometryWorker
    video: TrialVideo
    directory: Path

    @classmethod
    def open(cls, trial: TrialSpec, params: Params, out_dir: Path) -> _SimTrial:
        """A shifted trial's scene is ``params`` under its shift, its files in OUT/<shift>/trials
        (the folder made here)."""
        if trial.shift is not None:
            params, out_dir = shifted_params(params, trial.shift), out_dir / trial.shift.value / "trials"
            out_dir.mkdir(parents=True, exist_ok=True)
        sim = phantom_simulator(trial.phantom, params, trial.motion_seed)
        c = sim.scene.camera
        worker = _worker(params, Intrinsics(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy), hardware_timing=False)
        video = TrialVideo(out_dir / f"{trial.trial_id}.mp4", params.sample.fps, c.width, c.height)
        return cls(trial, sim, sim.state, SimCamera(sim, params.labels.stride), worker, video, out_dir)


def sim_trials(trials: list[TrialSpec], policy: PolicySpec, params: Params, out_dir: Path) -> list[dict[str, Any]]:
    """Run a group of simulated trials in lockstep (pipeline/runtime/lockstep.py), each round's
    decisions in one batch when the policy batches (StenoVLA-3D), else each trial's own policy
    in turn; judge each, write its log and video; return their summaries in order."""
    with ExitStack() as stack:
        runs = []
        for trial in trials:
            run = _SimTrial.open(trial, params, out_dir)
            stack.callback(run.video.close)
            runs.append(run)
        agents = [load_policy(policy, run.camera, params, run.trial.trial_id) for run in runs]
        for agent in agents:
            agent.reset()
        shared = agents[0]
        batched = isinstance(shared, BatchPolicy) and all(agent is shared for agent in agents)
        settings = LoopSettings.from_params(params)
        episodes = {
            i: episode(run.camera, SimActuator(run.sim), run.worker, settings, on_frame=run.video.frame)
            for i, run in enumerate(runs)
        }
        results = lockstep(episodes, shared.decide_batch if batched else _each_own(agents))
    return [_judged(run, results[i], policy, params) for i, run in enumerate(runs)]


def _each_own(agents: list[Policy]) -> DecideBatch:
    """A round's decisions by each trial's own policy (the rule-based ones: nothing to batch)."""
    return lambda observations: {i: agents[i].decide(o) for i, o in observations.items()}


def _judged(run: _SimTrial, result: EpisodeResult, policy: PolicySpec, params: Params) -> dict[str, Any]:
    """Judge one trial, write its log; its summary."""
    trial, spec, sim = run.trial, run.trial.phantom, run.sim
    verdict = judge_trial(result, run.camera.truth, sim.anatomy, params.labels.min_visible_px)
    summary = {"trial_id": trial.trial_id, "set": trial.trial_set.value, "organ": spec.organ.value}
    log = {
        **summary,
        "policy": policy.name.value,
        "motion_seed": trial.motion_seed,
        "phantom": {
            "recording_id": spec.recording_id,
            "seed": spec.seed,
            "opening_shape": spec.opening_shape.value,
            "polyps": spec.n_polyps,
            "ulcers": spec.n_ulcers,
            "start": asdict(run.start),
            "stenosis_mm": {"entry": sim.anatomy.stenosis.entry_mm, "exit": sim.anatomy.stenosis.exit_mm},
        },
        **verdict.as_dict(),
        **_run_log(result, {t.frame_index: t for t in run.camera.truth}),
    }
    with atomic_path(run.directory / f"{trial.trial_id}.json") as tmp:
        tmp.write_text(json.dumps(log, indent=1) + "\n")
    return {
        **summary,
        "success": verdict.success,
        "primary_cause": verdict.primary_cause.value if verdict.primary_cause else None,
        **_latency(result),
    }


def trial_groups(trials: list[TrialSpec], policy: PolicySpec, params: Params) -> list[list[TrialSpec]]:
    """The trials in the groups that run in lockstep: StenoVLA-3D's in equal groups of at most
    ``robot_trial.lockstep``, as many as a multiple of the executor's workers, so that no
    worker is left with a short last group while the others wait (72 trials, 2 workers,
    lockstep 16: six groups of 12, not four of 16 and one of 8); a rule-based policy's one
    by one (nothing to batch)."""
    if policy.name not in TRAINED_POLICIES or not trials:
        return [[trial] for trial in trials]
    workers = max(1, params.executor.workers)
    count = workers * -(-len(trials) // (workers * params.robot_trial.lockstep))
    size = -(-len(trials) // count)
    return [trials[i : i + size] for i in range(0, len(trials), size)]


def run_sim_trials(
    trials: list[TrialSpec], policy: PolicySpec, params: Params, out_dir: Path, desc: str = "robot-trial"
) -> list[dict[str, Any]]:
    """Run ``trials`` in their lockstep groups, in parallel as ``executor`` says, logs and videos
    into ``out_dir``; their summaries in order."""
    run = functools.partial(sim_trials, policy=policy, params=params, out_dir=out_dir)
    groups = trial_groups(trials, policy, params)
    return [t for group in map_episodes(run, groups, params.executor, desc=desc) for t in group]


def training_notes(policy: PolicySpec, params: Params) -> dict[str, Any]:
    """What Table I and the ablation table name a trained policy by: the recipe that trained it
    (``train.recipe``), its ablation switches, and the point-map backend its geometry comes from
    (``pointmaps.backend``: its training clips and the trials' geometry worker, as the paper's
    Steno-DAC and Steno-VGGT rows name their depth models; None without geometry fusion). All
    None for a rule-based policy."""
    if policy.checkpoint is None:
        return {"recipe": None, "ablation": None, "point_maps": None}
    spec = read_spec(policy.checkpoint)
    return {
        "recipe": spec.recipe,
        "ablation": spec.ablation.model_dump(),
        "point_maps": params.pointmaps.backend if spec.ablation.geometry_fusion else None,
    }


def robot_trial(
    policy: PolicySpec, out_dir: Path, metrics_path: Path, params: Params, open_loop: Path | None = None
) -> dict[str, Any]:
    """Run every simulated trial (in parallel, as ``executor`` says); write logs, videos, table and metrics."""
    loop_metrics = json.loads(open_loop.read_text()) if open_loop is not None else None
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        trials = run_sim_trials(trial_specs(params), policy, params, tmp)
        metrics = trial_metrics(policy.name, trials, loop_metrics, training_notes(policy, params))
        (tmp / "table.md").write_text(trial_table(metrics))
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
        worker = _worker(params, Intrinsics(fx=hw.fx, fy=hw.fy, cx=hw.cx, cy=hw.cy), hardware_timing=True)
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
