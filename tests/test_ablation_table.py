"""The ablation table gathered from `dvc exp show --json` of experiments it did not create.

tests/data/dvc_exp_show_ablation.json is what DVC 3.67 printed for a toy project queued with
one `dvc exp run --queue -S train.ablation.<switch>=false` per switch (then `dvc queue start`):
its stage wrote metrics/robot_trial_stenovla.json with made-up Table I rows (semantic null
without reasoning, which DVC leaves out of its JSON).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.evaluation.ablation_table import ablation_runs, ablation_table
from pipeline.stages.results import ResultsError, write_ablation_table

EXP_SHOW = Path(__file__).parent / "data/dvc_exp_show_ablation.json"


def _experiments() -> list[dict]:
    return json.loads(EXP_SHOW.read_text())


def test_each_setting_is_read_from_the_experiment_that_ran_it():
    runs = ablation_runs(_experiments())
    assert set(runs) == {(), ("reasoning",), ("persistent_memory",), ("temporal_memory",), ("geometry_fusion",)}
    assert runs[()].name == "master", "the committed baseline, not the workspace"
    assert runs[("reasoning",)].name == "no-reasoning" and runs[("reasoning",)].row["semantic"] is None
    expected = {"semantic": 80.0, "action": 75.0, "esophag": 0.0, "colon": 40.0, "avg": 1.0}
    assert runs[("geometry_fusion",)].row == expected


def test_the_table_lists_the_paper_order_then_the_paper_rows():
    table = ablation_table(_experiments())
    ours, paper = table.split("\n\n")[:2]
    methods = [line.split(" | ")[0].lstrip("| ") for line in ours.splitlines()[2:]]
    assert methods == [
        "w/o reasoning",
        "w/o persistent memory",
        "w/o temporal memory",
        "w/o geometry fusion",
        "StenoVLA-3D",
    ]
    assert "| w/o reasoning | -- | 75.0 | 50.0 | 40.0 | 1.0 | no-reasoning |" in ours
    assert "| w/o reasoning | -- | 56.5 | 47.2 | 41.7 | 48.5 |" in paper
    assert "| StenoVLA-3D | 95.2 | 83.4 | 88.9 | 77.8 | 86.3 |" in paper


def test_a_missing_switch_says_how_to_run_it_and_the_newest_rerun_wins():
    experiments = _experiments()
    groups = experiments[1]["experiments"]
    rerun = copy.deepcopy(next(g for g in groups if g["revs"][0]["name"] == "no-temporal_memory"))
    rerun["revs"][0]["name"] = "no-temporal_memory-again"
    rerun["revs"][0]["data"]["timestamp"] = "2099-01-01T00:00:00"
    rerun["revs"][0]["data"]["metrics"]["metrics/robot_trial_stenovla.json"]["data"]["table_i"]["action"] = 12.5
    groups.append(rerun)
    experiments[1]["experiments"] = [g for g in groups if g["revs"][0]["name"] != "no-persistent_memory"]
    table = ablation_table(experiments)
    assert "| w/o persistent memory | not run | not run | not run | not run | not run | " in table
    assert "`dvc exp run -S train.ablation.persistent_memory=false`" in table
    assert "| w/o temporal memory | 80.0 | 12.5 | 50.0 | 40.0 | 1.0 | no-temporal_memory-again |" in table


def test_the_command_writes_the_table_and_names_a_bad_listing(tmp_path):
    out = tmp_path / "reports/table_ablation.md"
    done = CliRunner().invoke(app, ["results-ablation", "--exp-show", str(EXP_SHOW), "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert out.read_text() == ablation_table(_experiments()) == done.output
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ResultsError, match="bad.json: not the JSON of dvc exp show"):
        write_ablation_table([(bad.read_text(), str(bad))], out)
    done = CliRunner().invoke(app, ["results-ablation", "--exp-show", str(bad), "--out", str(out)])
    assert done.exit_code == 1 and "bad.json" in done.output
    assert out.read_text() == ablation_table(_experiments()), "nothing overwritten"


def test_listings_of_several_workspaces_are_gathered_into_one_table(tmp_path):
    """Experiments run on two machines, each listed there by `dvc exp show --json`, make one table."""
    first, second = _experiments(), _experiments()
    here = {"no-reasoning", "no-persistent_memory"}
    first[1]["experiments"] = [g for g in first[1]["experiments"] if g["revs"][0]["name"] in here]
    second[1]["experiments"] = [g for g in second[1]["experiments"] if g["revs"][0]["name"] not in here]
    paths = [tmp_path / "first.json", tmp_path / "second.json"]
    for path, listing in zip(paths, (first, second), strict=True):
        path.write_text(json.dumps(listing))
    out = tmp_path / "table.md"
    alone = CliRunner().invoke(app, ["results-ablation", "--exp-show", str(paths[0]), "--out", str(out)])
    assert alone.exit_code == 0, alone.output
    assert "| w/o temporal memory | not run |" in alone.output and "| w/o reasoning | -- | 75.0 |" in alone.output
    args = ["results-ablation", "--exp-show", str(paths[0]), "--exp-show", str(paths[1]), "--out", str(out)]
    both = CliRunner().invoke(app, args)
    assert both.exit_code == 0, both.output
    assert both.output == out.read_text() == ablation_table(_experiments())
    missing = CliRunner().invoke(app, [*args[:3], "--exp-show", str(tmp_path / "gone.json"), "--out", str(out)])
    assert missing.exit_code == 1 and "gone.json: no such file" in missing.output


def test_the_endovla_baseline_of_a_run_is_its_row_with_three_switches_off():
    experiments = _experiments()
    master = experiments[1]["data"]
    master["params"]["params.yaml"]["data"]["train"]["endovla"] = {
        "reasoning": True,
        "temporal_memory": False,
        "persistent_memory": False,
        "geometry_fusion": False,
    }
    row = {"semantic": 70.0, "action": 60.0, "esophag": 10.0, "colon": 20.0, "avg": 40.0}
    master["metrics"]["metrics/robot_trial_endovla.json"] = {"data": {"policy": "endovla", "table_i": row}}
    runs = ablation_runs(experiments)
    assert runs[("persistent_memory", "temporal_memory", "geometry_fusion")].row == row
    assert runs[()].name == "master", "the full model's row is still its StenoVLA-3D metrics"
    table = ablation_table(experiments)
    assert (
        "| w/o persistent memory + temporal memory + geometry fusion | 70.0 | 60.0 | 10.0 | 20.0 | 40.0 | master |"
        in table
    )


def test_a_metrics_file_an_experiment_carried_over_from_its_baseline_is_the_baselines_run():
    """An experiment that re-ran only StenoVLA-3D (``dvc exp run -S train.ablation.X=false
    robot_trial_stenovla``) still lists the baseline's EndoVLA* metrics: that row is the baseline's."""
    experiments = _experiments()
    master = experiments[1]
    endovla = {"reasoning": True, "temporal_memory": False, "persistent_memory": False, "geometry_fusion": False}
    master["data"]["params"]["params.yaml"]["data"]["train"]["endovla"] = endovla
    row = {"semantic": 70.0, "action": 60.0, "esophag": 10.0, "colon": 20.0, "avg": 40.0}
    file = {"data": {"policy": "endovla", "ablation": endovla, "table_i": row}}
    master["data"]["metrics"]["metrics/robot_trial_endovla.json"] = file
    revs = [rev for group in master["experiments"] for rev in group["revs"]]
    assert revs and all(rev["data"]["timestamp"] > master["data"]["timestamp"] for rev in revs)
    for rev in revs:
        rev["data"]["metrics"]["metrics/robot_trial_endovla.json"] = copy.deepcopy(file)
    runs = ablation_runs(experiments)
    assert runs[("persistent_memory", "temporal_memory", "geometry_fusion")].name == "master"
    assert runs[("reasoning",)].name == "no-reasoning", "each experiment's own StenoVLA-3D row still counts"
    rerun = copy.deepcopy(file)
    rerun["data"]["table_i"] = {**row, "action": 61.0}
    revs[0]["data"]["metrics"]["metrics/robot_trial_endovla.json"] = rerun
    assert ablation_runs(experiments)[("persistent_memory", "temporal_memory", "geometry_fusion")].row["action"] == 61.0
