"""``endocausal zero-shot``: the policy, unchanged, under unseen domain shifts (the paper's Table III).

For each shift of ``zero_shot.shifts`` (pipeline/phantom/shifts.py):

- open loop: the recordings of ``evaluate.split`` (test) re-simulated under the shift, from the
  same phantoms and operator draws, and labelled by the same rules from the shifted scene's
  annotations (pipeline/stages/dataset_chain.py); Semantic and Action as the evaluate stage
  scores them, on the first ``zero_shot.max_decisions`` decisions of each episode;
- closed loop: ``zero_shot.trials_per_procedure`` seen trials per procedure (the sample's
  phantoms from their entrance pose) under the shift; Esophag. and Colon. are their success.
  Every shift's trials run in one set, in lockstep groups across shifts, so a StenoVLA-3D
  decides them in batches as the robot-trial stage does.

The trial groups and the shifts' open loops are the jobs of one parallel map (``executor``):
each worker loads the policy once, and a shift's re-simulation runs in its worker, one
recording after another, beside the trials instead of before them.

Outputs (OUT replaced in one rename)::

    OUT/<shift>/evaluation/  the open-loop predictions, confusion and per-state accuracy
    OUT/<shift>/trials/      each trial's log and video
    OUT/shifts.png           one view of a test phantom unshifted and under each shift
    TABLE                    the zero-shot table beside the paper's rows
    METRICS                  per shift: the row, decisions evaluated, trials per procedure
"""

from __future__ import annotations

import functools
import json
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.config import Params
from pipeline.core.executor import map_episodes
from pipeline.evaluation.trials import TrialError, TrialSpec, seen_trials, trial_metrics
from pipeline.evaluation.zero_shot_table import zero_shot_table
from pipeline.phantom.camera import TipState
from pipeline.phantom.episode import RecordingSpec, build_phantom, phantom_simulator
from pipeline.phantom.recordings import recording_specs
from pipeline.phantom.shifts import shifted_params
from pipeline.runtime.policy import Policy
from pipeline.stages.dataset_chain import simulated_dataset
from pipeline.stages.evaluate import evaluate, write_evaluation
from pipeline.stages.robot_trial import PolicySpec, load_policy, sim_trials, training_notes, trial_groups
from schemas.atomic import atomic_path
from schemas.split import SplitAssignment
from schemas.tables import read_records
from schemas.vocab import DomainShift, PolicyName

GRID_AHEAD_MM = 30.0  # the grid's view: this far before the stenosis, on the lumen axis


def shifted_recordings(dataset: Path, params: Params) -> list[RecordingSpec]:
    """The sample recordings of ``evaluate.split`` in the assembled ``dataset``: the phantoms to re-simulate."""
    split = params.evaluate.split
    assigned = read_records(dataset / "tables" / "split_assignments.parquet", SplitAssignment)
    wanted = sorted(a.recording_id for a in assigned if a.split is split)
    specs = {s.recording_id: s for s in recording_specs(params)}
    if unknown := [r for r in wanted if r not in specs]:
        raise TrialError(
            f"{dataset}: {split.value} recordings {', '.join(unknown)} are not the sample's simulated ones: "
            "a domain shift is made by re-simulating a phantom"
        )
    if not wanted:
        raise TrialError(f"{dataset}: the {split.value} split has no recording to re-simulate (evaluate.split)")
    return [specs[r] for r in wanted]


def _open_loop(policy: Policy, specs: list[RecordingSpec], shifted: Params, out: Path) -> dict[str, Any]:
    """Re-simulate ``specs`` under the shift, replay their episodes, write and return the scores."""
    split = shifted.evaluate.split
    with tempfile.TemporaryDirectory(prefix="zero-shot-") as work:
        root = simulated_dataset(specs, shifted, Path(work), split)
        history = getattr(policy, "history", shifted.train.prompt.history)
        results = evaluate(policy, root, split, history, shifted.evaluate.lockstep, shifted.zero_shot.max_decisions)
        reasoning = policy.model.spec.ablation.reasoning if hasattr(policy, "model") else True
        return write_evaluation(results, out / "evaluation", out / "evaluation" / "metrics.json", reasoning)


def _job(
    job: DomainShift | list[TrialSpec], policy: PolicySpec, specs: list[RecordingSpec], params: Params, out_dir: Path
) -> dict[str, Any] | list[dict[str, Any]]:
    """One job of the stage, in a worker: a lockstep group of trials (their summaries), or a
    shift's open loop (its scores), re-simulated in this process alone (the workers are busy)."""
    if isinstance(job, list):
        return sim_trials(job, policy, params, out_dir)
    shifted = shifted_params(params, job)
    alone = shifted.model_copy(update={"executor": shifted.executor.model_copy(update={"workers": 1})})
    return _open_loop(load_policy(policy, None, params, "open-loop"), specs, alone, out_dir / job.value)


def _trials_params(params: Params) -> Params:
    trials = params.robot_trial.model_copy(update={"trials_per_procedure": params.zero_shot.trials_per_procedure})
    return params.model_copy(update={"robot_trial": trials})


def zero_shot(
    policy: PolicySpec, dataset: Path, out_dir: Path, table: Path, metrics_path: Path, params: Params
) -> dict:
    """Every shift's open-loop scores and trials; writes OUT, TABLE and METRICS (each atomically)."""
    specs = shifted_recordings(dataset, params)
    shifts, seen = params.zero_shot.shifts, seen_trials(_trials_params(params))
    trials = [replace(t, shift=shift) for shift in shifts for t in seen]
    groups = trial_groups(trials, policy, params)
    open_loops = [] if policy.name is PolicyName.EXPERT else shifts  # the expert needs a live simulator
    recipe = training_notes(policy, params)["recipe"]
    metrics: dict[str, Any] = {"policy": policy.name.value, "recipe": recipe, "shifts": {}}
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        run = functools.partial(_job, policy=policy, specs=specs, params=params, out_dir=tmp)
        done = list(map_episodes(run, [*groups, *open_loops], params.executor, desc="zero-shot"))
        summaries = [summary for group in done[: len(groups)] for summary in group]
        loops = {shift: None for shift in shifts} | dict(zip(open_loops, done[len(groups) :]))
        for shift in shifts:
            loop = loops[shift]
            row = trial_metrics(policy.name, [s for t, s in zip(trials, summaries) if t.shift is shift], loop)
            metrics["shifts"][shift.value] = {
                "row": row["table_i"],
                "decisions": loop["decisions"] if loop else 0,
                "trials_per_procedure": params.zero_shot.trials_per_procedure,
                "failures": row["seen"]["failures"],
            }
        cv2.imwrite(str(tmp / "shifts.png"), cv2.cvtColor(shift_grid(specs[0], params), cv2.COLOR_RGB2BGR))
    table.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(table) as tmp:
        tmp.write_text(zero_shot_table(metrics))
    metrics_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(metrics_path) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def shift_grid(spec: RecordingSpec, params: Params) -> np.ndarray:
    """One RGB view of ``spec``'s phantom, unshifted and under each shift (the paper's figure),
    side by side, each named; the view is on the lumen axis before the stenosis."""
    at = build_phantom(spec, params).stenosis.entry_mm - GRID_AHEAD_MM
    tiles = []
    views = [("in domain", params)] + [(s.value, shifted_params(params, s)) for s in params.zero_shot.shifts]
    for name, shifted in views:
        sim = phantom_simulator(spec, shifted, motion_seed=0, start=TipState(at, 0.0, 0.0, 0.0))
        image = np.ascontiguousarray(sim.observe().render.rgb)
        cv2.putText(image, name, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(image, name, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(image)
    return np.concatenate(tiles, axis=1)
