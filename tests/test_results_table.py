"""Table I from the robot-trial metrics of each policy."""

from __future__ import annotations

import json

import pytest

from pipeline.evaluation.table_i import PAPER_ROW
from pipeline.stages.results import write_results


def _metrics(policy: str, semantic: float | None, esophag: float, colon: float, unseen: float | None = 0.0) -> dict:
    row = {"semantic": semantic, "action": semantic, "esophag": esophag, "colon": colon}
    scored = [v for v in row.values() if v is not None]
    return {
        "policy": policy,
        "seen": {"trials_per_procedure": 2},
        "unseen": {"trials_per_procedure": 0 if unseen is None else 3},
        "table_i": row | {"avg": sum(scored) / len(scored)},
        "generalisation": {"esophag": unseen, "colon": unseen, "avg": unseen},
        "latency_s": {"policy": {"mean": 0.5, "std": 0.1, "n": 9}, "geometry": {"mean": None, "std": None, "n": 0}},
    }


def test_rows_follow_the_paper_rows_in_the_given_order(tmp_path):
    paths = []
    policies = (
        _metrics("stenovla3d", 10.0, 50.0, 0.0) | {"recipe": "scratch", "point_maps": "photometric"},
        _metrics("expert", None, 100.0, 100.0, unseen=50.0),
        _metrics("forward", None, 0.0, 0.0),
        _metrics("random", None, 0.0, 0.0, unseen=None),
    )
    for m in policies:
        paths.append(tmp_path / f"{m['policy']}.json")
        paths[-1].write_text(json.dumps(m))
    table = write_results(paths, tmp_path / "out/table_i.md")
    assert (tmp_path / "out/table_i.md").read_text() == table
    lines = table.splitlines()
    assert lines[0].startswith("| Method | Semantic | Action | Esophag. | Colon. | Avg. |")
    assert f"| {PAPER_ROW['semantic']:.1f} | {PAPER_ROW['action']:.1f} |" in lines[2]
    stenovla = (
        "| stenovla3d, scratch recipe, photometric point maps (simulated phantom) | 10.0 | 10.0 | 50.0 | 0.0 | 17.5 "
        "| 2 | decision 0.500 s"
    )
    assert lines[3] == "| EndoVLA* (paper, physical robot) | 80.2 | 67.3 | 50.0 | 55.6 | 63.3 | 36 | 35.12 s |"
    assert lines[4] == "| pi0.5 (paper, physical robot) | -- | 55.2 | 33.3 | 22.2 | 36.9 | 36 | 1.45 s |"
    assert lines[5].startswith(stenovla)
    assert lines[6].startswith("| expert (simulated phantom) | -- | -- | 100.0 | 100.0 | 100.0 | 2 |")
    assert lines[7].startswith("| forward (simulated phantom) | -- | -- | 0.0 | 0.0 | 0.0 | 2 |")
    assert lines[8].startswith("| random (simulated phantom) | -- | -- | 0.0 | 0.0 | 0.0 | 2 |")
    assert lines[9] == "" and lines[10].startswith("| Generalisation (unseen phantoms) | Esophag. | Colon. | Avg. |")
    assert lines[12:16] == [
        "| stenovla3d | 0.0 | 0.0 | 0.0 | 3 |",
        "| expert | 50.0 | 50.0 | 50.0 | 3 |",
        "| forward | 0.0 | 0.0 | 0.0 | 3 |",
        "| random | -- | -- | -- | 0 |",
    ]
    assert "phantoms used for collection" in table and "never used" in table, "the footnote says which is which"


def test_an_unreadable_metrics_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="missing.json"):
        write_results([tmp_path / "missing.json"], tmp_path / "table.md")
    assert not (tmp_path / "table.md").exists()


def test_a_policy_scored_open_loop_only_gets_a_row_without_trials(tmp_path):
    trials = tmp_path / "expert.json"
    trials.write_text(json.dumps(_metrics("expert", None, 100.0, 100.0)))
    evaluation = tmp_path / "evaluate_continuous.json"
    evaluation.write_text(json.dumps({"semantic": None, "action": 42.25, "latency_s": {"mean": 0.0021, "p95": 0.003}}))
    table = write_results([trials], tmp_path / "table_i.md", {"continuous": evaluation})
    row = "| continuous (open loop only) | -- | 42.2 | -- | -- | 42.2 | -- | decision 0.002 s (open loop) |"
    assert row in table.splitlines()
    assert "| continuous |" not in table, "no generalisation row: it ran no trials"
    assert "can neither name lesions nor report" in table
    with pytest.raises(ValueError, match="gone.json: cannot read open-loop metrics"):
        write_results([trials], tmp_path / "t.md", {"continuous": tmp_path / "gone.json"})


def test_the_results_stage_writes_the_ablation_rows_it_trained(tmp_path):
    full = {"reasoning": True, "temporal_memory": True, "persistent_memory": True, "geometry_fusion": True}
    endovla = full | {"temporal_memory": False, "persistent_memory": False, "geometry_fusion": False}
    paths = []
    for m in (
        _metrics("stenovla", 30.0, 50.0, 0.0) | {"recipe": "scratch", "ablation": full},
        _metrics("endovla", 20.0, 0.0, 0.0) | {"recipe": "scratch", "ablation": endovla},
        _metrics("expert", None, 100.0, 100.0),
    ):
        paths.append(tmp_path / f"{m['policy']}.json")
        paths[-1].write_text(json.dumps(m))
    write_results(paths, tmp_path / "table_i.md", ablation_out=tmp_path / "table_ablation.md")
    table = (tmp_path / "table_ablation.md").read_text()
    ours = table.split("\n\n")[0].splitlines()[2:]
    assert ours[4] == "| StenoVLA-3D | 30.0 | 30.0 | 50.0 | 0.0 | 27.5 | stenovla |"
    assert (
        ours[5]
        == "| w/o persistent memory + temporal memory + geometry fusion | 20.0 | 20.0 | 0.0 | 0.0 | 10.0 | endovla |"
    )
    assert (
        ours[0].startswith("| w/o reasoning | not run |")
        and "`dvc exp run -S train.ablation.reasoning=false`" in ours[0]
    )
    assert "expert" not in table and "this `dvc repro` trained" in table
