"""Closed-loop trials (SPEC §4, Trial protocol, Trial success): the trials, the judging, the metrics.

Two sets of trials per procedure (esophagus, colon), each from its phantom's fixed entrance pose
(:func:`pipeline.phantom.episode.entrance_pose`):

- ``seen`` (the paper's protocol, Table I): ``robot_trial.trials_per_procedure`` trials on the
  phantoms used for collection, the sample's recordings of that organ in turn
  (:func:`pipeline.phantom.recordings.recording_specs`);
- ``unseen`` (generalisation, reported apart): ``robot_trial.unseen_trials_per_procedure``
  trials, each on a phantom drawn anew (opening shape, polyps, ulcers, seed) whose seed no
  recording of the sample has.

Every trial has its own motion seed (the tip's heading drift and the sensor noise), so trials
on one phantom differ; all draws come from ``robot_trial.seed``. A trial is judged from the
simulator's ground truth on the five criteria of SPEC §4:

1. ``lesions_detected``: every available polyp or ulcer (its hull covering at least
   ``labels.min_visible_px`` at a decision: SPEC §3.13, the labels' and the expert's rule) is
   named in the reasoning at a decision where it is in view;
2. ``stenosis_kept_in_view``: the reasoning names the stenosis opening while it is in view,
   the policy confirms it (navigation state align_stenosis or later), and from then until the
   tip reaches the entry the opening is in view at every decision;
3. ``no_polyp_contact``: the tip never touches a polyp;
4. ``stop_in_normal_lumen``: the policy ends the episode with ``stop`` and ``completed`` with
   the tip past the stenosis's distal shoulder (the normal lumen);
5. ``report_correct``: the report (memory heads at 0.5, last valid opening shape) equals the
   truth: the classes present by SPEC §3.13 and the phantom's opening shape.

A failed trial's primary cause is the first, in this order, of the causes of its failed
criteria: ``detection`` (a lesion not named, the stenosis not identified), ``reasoning``
(completion claimed before the normal lumen, or the episode ended by malformed outputs),
``navigation`` (the stenosis lost from view, polyp contact, no stop within
``runtime.max_decisions``, an incomplete termination), ``reporting`` (a wrong report).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from pipeline.config import Params
from pipeline.evaluation.table_i import row_average
from pipeline.phantom.anatomy import Anatomy
from pipeline.phantom.episode import RecordingSpec
from pipeline.phantom.recordings import recording_specs
from pipeline.phantom.render import STENOSIS, instance_table
from pipeline.rules.reasoning import named_instances
from pipeline.rules.report import EpisodeReport, present_classes, visible
from pipeline.runtime.loop import DecisionRecord, EpisodeEnd, EpisodeResult
from pipeline.runtime.sim_backend import FrameTruth
from schemas.errors import EndoCausalError
from schemas.vocab import (
    OPENING_SHAPE_CLASSES,
    DomainShift,
    InstanceClass,
    LesionClass,
    NavigationState,
    Organ,
    PolicyName,
)

PROCEDURES = (Organ.ESOPHAGUS, Organ.COLON)
CRITERIA = ("lesions_detected", "stenosis_kept_in_view", "no_polyp_contact", "stop_in_normal_lumen", "report_correct")
_CONFIRMED = frozenset(NavigationState) - {NavigationState.EXPLORE_LUMEN}


class TrialError(EndoCausalError, ValueError):
    """The trials cannot run as asked: no phantom to run on, a policy without what it needs, a checkpoint
    the runtime cannot feed."""


class FailureCause(StrEnum):
    """Primary causes of a failed trial, in priority order."""

    DETECTION = "detection"
    REASONING = "reasoning"
    NAVIGATION = "navigation"
    REPORTING = "reporting"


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
            "truth_report": report_dict(self.truth),
        }


class TrialSet(StrEnum):
    """Which phantoms a trial runs on."""

    SEEN = "seen"  # the phantoms used for collection (the sample's recordings): Table I
    UNSEEN = "unseen"  # phantoms the sample never used: generalisation


@dataclass(frozen=True)
class TrialSpec:
    """One simulated trial: its phantom (a recording's spec), the seed of the tip's motion and
    noise, and the zero-shot domain shift it is simulated under (None: the sample's scene)."""

    trial_id: str
    trial_set: TrialSet
    phantom: RecordingSpec
    motion_seed: int
    shift: DomainShift | None = None


def _rng(params: Params, trial_set: TrialSet, organ_index: int, i: int) -> np.random.Generator:
    key = (list(TrialSet).index(trial_set), organ_index, i)
    return np.random.default_rng(np.random.SeedSequence(params.robot_trial.seed, spawn_key=key))


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


def seen_trials(params: Params) -> list[TrialSpec]:
    """Per organ, ``trials_per_procedure`` trials cycling over the sample's recordings of that organ."""
    recordings = recording_specs(params)
    specs = []
    for organ_index, organ in enumerate(PROCEDURES):
        phantoms = [r for r in recordings if r.organ is organ]
        if not phantoms:
            raise TrialError(f"the sample has no {organ.value} recording to run the seen trials on")
        for i in range(params.robot_trial.trials_per_procedure):
            rng = _rng(params, TrialSet.SEEN, organ_index, i)
            trial_id = f"{TrialSet.SEEN.value}-{organ.value}-{i:03d}"
            specs.append(TrialSpec(trial_id, TrialSet.SEEN, phantoms[i % len(phantoms)], _seed(rng)))
    return specs


def unseen_trials(params: Params) -> list[TrialSpec]:
    """Per organ, ``unseen_trials_per_procedure`` trials, each on a newly drawn phantom (opening shape,
    lesion counts, a seed no recording of the sample has)."""
    used = {r.seed for r in recording_specs(params)}
    specs = []
    for organ_index, organ in enumerate(PROCEDURES):
        for i in range(params.robot_trial.unseen_trials_per_procedure):
            rng = _rng(params, TrialSet.UNSEEN, organ_index, i)
            trial_id = f"{TrialSet.UNSEEN.value}-{organ.value}-{i:03d}"
            shape = OPENING_SHAPE_CLASSES[int(rng.integers(len(OPENING_SHAPE_CLASSES)))]
            n_polyps = int(rng.integers(0, params.phantom.max_polyps + 1))
            n_ulcers = int(rng.integers(0, params.phantom.max_ulcers + 1))
            seed = _seed(rng)
            while seed in used:
                seed = _seed(rng)
            phantom = RecordingSpec(trial_id, organ, shape, n_polyps, n_ulcers, seed)
            specs.append(TrialSpec(trial_id, TrialSet.UNSEEN, phantom, _seed(rng)))
    return specs


def trial_specs(params: Params) -> list[TrialSpec]:
    """Every simulated trial: the seen set, then the unseen one."""
    return seen_trials(params) + unseen_trials(params)


def judge_trial(result: EpisodeResult, truth: list[FrameTruth], anatomy: Anatomy, min_visible_px: float) -> Verdict:
    """The five criteria of SPEC §4 from the simulator's ground truth (see the module doc)."""
    at = {t.frame_index: t for t in truth}
    decisions = result.decisions
    named = [named_instances(d.reasoning or "") for d in decisions]

    def px(d: DecisionRecord, instance_id: int) -> int:
        return at[d.frame_index].pixels.get(instance_id, 0)

    def area(d: DecisionRecord, instance_id: int) -> float:
        return (at[d.frame_index].hull_areas or {}).get(instance_id, 0.0)

    table = instance_table(anatomy)
    largest = [
        {
            LesionClass(c.value): max((area(d, i.instance_id) for i in table if i.instance_class is c), default=0.0)
            for c in (InstanceClass.POLYP, InstanceClass.ULCER, InstanceClass.STENOSIS)
        }
        for d in decisions
    ]
    present = present_classes(largest, min_visible_px)
    failures: list[Failure] = []
    for info in table:
        if info.instance_class not in (InstanceClass.POLYP, InstanceClass.ULCER):
            continue
        if not any(visible(area(d, info.instance_id), min_visible_px) for d in decisions):
            continue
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

    expected = EpisodeReport(
        LesionClass.POLYP in present, LesionClass.ULCER in present, LesionClass.STENOSIS in present, stenosis.shape
    )
    if result.report != expected:
        detail = f"reported {result.report.text()!r}, truth {expected.text()!r}"
        failures.append(Failure("report_correct", FailureCause.REPORTING, detail))
    return Verdict(expected, tuple(failures))


def report_dict(report: EpisodeReport) -> dict[str, Any]:
    """The report as JSON values (a trial log's ``report`` and ``truth_report``)."""
    return {**asdict(report), "opening_shape": report.opening_shape.value}


def _mean_std(values: list[float]) -> dict[str, float | int | None]:
    return {
        "mean": round(float(np.mean(values)), 4) if values else None,
        "std": round(float(np.std(values)), 4) if values else None,
        "n": len(values),
    }


def _set_metrics(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Success per procedure (%, ``None`` without trials) and failures by primary cause, of one set."""
    success: dict[str, float | None] = {}
    failures = {}
    for organ in PROCEDURES:
        of_organ = [t for t in trials if t["organ"] == organ.value]
        success[organ.value] = round(100 * sum(t["success"] for t in of_organ) / len(of_organ), 2) if of_organ else None
        causes = Counter(t["primary_cause"] for t in of_organ if t["primary_cause"])
        failures[organ.value] = {c.value: causes[c.value] for c in FailureCause}
    return {"trials_per_procedure": len(trials) // len(PROCEDURES), "success": success, "failures": failures}


def trial_metrics(
    policy: PolicyName,
    trials: list[dict[str, Any]],
    open_loop: dict[str, Any] | None,
    training: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Per set (seen, unseen): success per procedure (%) and failures by primary cause; the Table I row
    (open-loop scores and the seen success), the generalisation row (unseen success), latency; and
    what ``training`` says of a trained policy (recipe, ablation switches, point-map backend)."""
    sets = {s.value: _set_metrics([t for t in trials if t["set"] == s.value]) for s in TrialSet}
    seen, unseen = sets[TrialSet.SEEN.value]["success"], sets[TrialSet.UNSEEN.value]["success"]
    row: dict[str, float | None] = {
        "semantic": open_loop["semantic"] if open_loop else None,
        "action": open_loop["action"] if open_loop else None,
        "esophag": seen[Organ.ESOPHAGUS.value],
        "colon": seen[Organ.COLON.value],
    }
    generalisation: dict[str, float | None] = {
        "esophag": unseen[Organ.ESOPHAGUS.value],
        "colon": unseen[Organ.COLON.value],
    }
    return {
        "policy": policy.value,
        "recipe": None,
        "ablation": None,
        "point_maps": None,
        **(training or {}),
        **sets,
        "table_i": row | {"avg": row_average(row)},
        "generalisation": generalisation | {"avg": row_average(generalisation)},
        "latency_s": {
            "policy": _mean_std([s for t in trials for s in t["policy_s"]]),
            "geometry": _mean_std([s for t in trials for s in t["geometry_s"]]),
        },
    }
