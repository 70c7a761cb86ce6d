"""End to end: the DVC DAG on a tiny sample, in a copy of the working tree (slow)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from pipeline.config import load_params
from pipeline.rules.action import centre_offset, motion_action
from schemas.records import Decision
from schemas.tables import read_records
from schemas.vocab import STEERING_ACTIONS, MotionAction
from tests.project_copy import ROOT, copy_project, run, set_params
from training.spec import read_spec

DAG = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
STAGES = tuple(DAG)
UP_TO_HULLS = {"sample", "ingest", "propose", "export_review", "review_import", "hulls"}
BEFORE_ASSEMBLE = UP_TO_HULLS | {"labels", "split", "augment", "pointmaps"}  # what data/endocausal is built from


def _ran(output: str) -> set[str]:
    """The stages that ran, a foreach group (train@stage1, train@stage2) by its name."""
    return {name.split("@", 1)[0] for name in re.findall(r"Running stage '([^']+)'", output)}


def _deps(stage: dict) -> list[str]:
    return [str(dep) for dep in stage.get("do", stage).get("deps", [])]


def _tables_read(stage: dict) -> bool:
    return any(dep.startswith(("data/", "models/")) for dep in _deps(stage))


def _reads_dataset(stage: dict) -> bool:
    return any(dep.startswith("data/endocausal") for dep in _deps(stage))


def _changed(status: str) -> set[str]:
    """The stages `dvc status` lists as changed, a foreach group by its name."""
    return {name.split("@", 1)[0] for name in re.findall(r"^(\S+):$", status, flags=re.M)}


def _assert_trained(project: Path) -> None:
    """What the training stages leave: both stages' losses and plots, the LoRA adapters, the
    controller state in stage 2 only, f_psi's reconstruction loss, the EndoVLA* baseline's
    switches in its checkpoint and its row in Table I; and the policy benchmark runs on the
    trained checkpoint."""
    for stage in ("stage1", "stage2"):
        summary = json.loads((project / f"metrics/train_{stage}/metrics.json").read_text())
        assert {"lm", "lesion", "write", "report", "total"} <= set(summary["loss"]) | set(summary["epoch_mean"])
        assert (project / f"metrics/train_{stage}/plots/metrics/loss/lm.tsv").read_text().startswith("step\tlm")
        assert (project / f"models/{stage}/lora/adapter_model.safetensors").is_file()
    assert not read_spec(project / "models/stage1").controller_state
    assert read_spec(project / "models/stage2").controller_state
    endovla = load_params(project / "params.yaml").train.endovla
    assert read_spec(project / "models/endovla_stage2").ablation == endovla and not endovla.geometry_fusion
    table = (project / "reports/table_i.md").read_text()
    assert "| stenovla, scratch recipe, photometric point maps (simulated phantom) |" in table
    assert "| endovla, scratch recipe (simulated phantom) |" in table
    ablation = (project / "reports/table_ablation.md").read_text()
    assert re.search(r"^\| StenoVLA-3D \|.* \| stenovla \|$", ablation, re.M), "the full model's row"
    assert re.search(
        r"^\| w/o persistent memory \+ temporal memory \+ geometry fusion \|.* \| endovla \|$", ablation, re.M
    )
    pretrain = json.loads((project / "metrics/pretrain_pointmap/metrics.json").read_text())
    assert "reconstruction_l1" in pretrain["pretrain"]
    bench = run(["endocausal", "bench", "policy", "--params", "params.yaml", "--checkpoint", "models/stage2"], project)
    assert "KV cache off" in bench and "KV cache on" in bench and "1 decisions)" in bench


def _assert_relabelled_by_the_rule(before: list[Decision], after: list[Decision], tau_a: float) -> None:
    """Only the motion rule's labels change with tau_a: stop and backward overrides and the
    teleoperated rows stay, every other row is the rule applied to its target's offset."""
    assert [(d.episode_id, d.frame_index, d.is_transition) for d in before] == [
        (d.episode_id, d.frame_index, d.is_transition) for d in after
    ]
    for old, new in zip(before, after):
        if old.motion_action in (MotionAction.STOP, MotionAction.BACKWARD) or old.target_cx is None:
            assert new.motion_action is old.motion_action
        else:
            offset = centre_offset(new.target_cx, new.target_cy, new.image_width, new.image_height)
            assert new.motion_action is motion_action(*offset, tau_a), (new.episode_id, new.frame_index)
    steering = {(d.episode_id, d.frame_index) for d in before if d.motion_action in STEERING_ACTIONS}
    assert {(d.episode_id, d.frame_index) for d in after if d.motion_action in STEERING_ACTIONS} <= steering


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """The project copy at CI sizes: the full repro trains, evaluates and runs four policies'
    trials. One augmented variant per recording, one seen and one unseen trial per organ,
    trials cut at 20 decisions (the stages are checked here, not success: an expert trial
    needs about 75, and tests/test_robot_trial.py checks that it succeeds), 128 new tokens at
    most (the copy's longest target was 105: the budget guard checks it) and one timed
    decision in the policy benchmark, the open-loop evaluation on each episode's first 16
    decisions, and the zero-shot stage under one shift on 4 decisions per episode. (The
    recordings cannot be cut shorter with ``sample.max_frames``: an episode must reach the
    stenosis, 360 frames are too few.)"""
    project = copy_project(tmp_path_factory.mktemp("project"))
    train = yaml.safe_load((project / "params.yaml").read_text())["train"]
    train["latency"]["decisions"] = 1
    train["decode"]["max_new_tokens"] = 128
    trials = {"trials_per_procedure": 1, "unseen_trials_per_procedure": 1}
    set_params(project, augment={"variants": 1}, runtime={"max_decisions": 20})
    set_params(project, robot_trial=trials, train=train)
    set_params(project, evaluate={"max_decisions": 16}, zero_shot={"shifts": ["reflection"], "max_decisions": 4})
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qam", "CI sizes"], project)
    return project


@pytest.mark.slow
def test_dvc_repro_builds_everything_and_reruns_only_what_changed(project):
    assert _ran(run(["dvc", "repro"], project)) == set(STAGES)
    manifest = pq.read_table(project / "data/ingest/manifest.parquet")
    assert manifest.num_rows == 2 * 3
    assert set(manifest.column("kind").to_pylist()) == {"video", "commands", "metadata"}
    assert pq.read_table(project / "data/proposals/proposals.parquet").num_rows > 0
    decisions = pq.read_table(project / "data/labels/decisions.parquet")
    assert decisions.num_rows > 0 and set(decisions.column("episode_id").to_pylist()) == {
        f"sim-{i:03d}-{organ}-original" for i, organ in ((0, "esophagus"), (1, "colon"))
    }
    assert pq.read_table(project / "data/labels/episodes.parquet").num_rows == 2
    assert "stride_decisions" in json.loads((project / "data/endocausal/meta/stats.json").read_text())
    statuses = set(pq.read_table(project / "data/review/instances.parquet").column("review_status").to_pylist())
    assert statuses <= {"accepted", "edited", "added", "deleted"} and statuses
    dag = run(["dvc", "dag"], project)
    assert all(stage in dag for stage in STAGES)
    _assert_trained(project)

    again = run(["dvc", "repro"], project)
    assert "didn't change, skipping" in again and not _ran(again)

    # The record types are code every reader of a table runs: changing them re-runs each one.
    records = project / "schemas/records.py"
    original = records.read_text()
    records.write_text(original + "\nLOOKED_AT = True\n")
    assert {name for name, stage in DAG.items() if _tables_read(stage)} <= _changed(run(["dvc", "status"], project))
    records.write_text(original)
    assert "up to date" in run(["dvc", "status"], project)

    # The lab's way: the annotators' exports live in their own folder; a new export re-runs
    # the review import and no other dataset stage (the assembly records the review params,
    # so it and what reads the dataset re-run too). The checks below stop at the assembly:
    # what comes after it re-runs from it as the first repro showed, and CI's time is kept.
    reviewed = project / "data/reviewed/cvat"
    shutil.copytree(project / "data/annotations/cvat", reviewed)
    set_params(project, review={"dir": "data/reviewed/cvat"})
    rerun = _ran(run(["dvc", "repro", "assemble"], project))
    assert "review_import" in rerun and not rerun & (BEFORE_ASSEMBLE - {"review_import"})
    xml = sorted(reviewed.glob("*.xml"))[0]
    xml.write_text(xml.read_text().replace('label="lumen"', 'label="tumour"', 1))
    set_params(project, review={"lenient": True})
    rerun = _ran(run(["dvc", "repro", "assemble"], project))
    assert "review_import" in rerun and not rerun & (UP_TO_HULLS - {"review_import", "hulls"})
    assert "unknown label 'tumour'" in (project / "data/review/report.md").read_text()

    before = read_records(project / "data/labels/decisions.parquet", Decision)
    experiment = run(["dvc", "exp", "run", "-S", "labels.tau_a=30", "assemble"], project)
    rerun = _ran(experiment)
    assert "labels" in rerun and not rerun & UP_TO_HULLS, "a labelling parameter re-runs only labelling and after"
    _assert_relabelled_by_the_rule(before, read_records(project / "data/labels/decisions.parquet", Decision), 30)

    # A sampling parameter rebuilds every dataset stage; then the review export and every stage
    # that reads the dataset are out of date (the first repro showed the rest follows). The
    # review is the new sample's own again: the copied exports above belong to the old frames.
    set_params(project, sample={"width": 112}, review={"dir": "data/annotations/cvat", "lenient": False})
    assert _ran(run(["dvc", "repro", "assemble"], project)) == BEFORE_ASSEMBLE - {"export_review"} | {"assemble"}
    widths = pq.read_table(project / "data/ingest/recordings.parquet").column("width").to_pylist()
    assert widths == [112, 112]
    stale = {"export_review"} | {name for name, stage in DAG.items() if _reads_dataset(stage)}
    assert stale <= _changed(run(["dvc", "status"], project))
