"""The loss-curve picture reads what dvclive writes during training, stage 2 after stage 1."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from dvclive import Live

from pipeline.tools.loss_curves import (
    LossCurveError,
    backbone_vocab_size,
    draw_loss_curves,
    moving_mean,
    stage_series,
)


def _log_stage(directory: Path, lm: list[float]) -> Path:
    with Live(str(directory), save_dvc_exp=False, dvcyaml=None) as live:
        for value in lm:
            live.log_metric("loss/lm", value)
            live.log_metric("loss/total", 2 * value)
            live.next_step()
    return directory


def test_stage_two_continues_the_step_axis_of_stage_one(tmp_path: Path) -> None:
    first = _log_stage(tmp_path / "train_stage1", [6.9, 3.0, 1.0])
    second = _log_stage(tmp_path / "train_stage2", [0.9, 0.5])
    series = stage_series([first, second], ["stage1", "stage2"])
    lm = {s.stage: s for s in series if s.loss == "lm"}
    assert lm["stage1"].steps.tolist() == [0, 1, 2]
    assert lm["stage2"].steps.tolist() == [3, 4]
    assert lm["stage2"].values.tolist() == [0.9, 0.5]
    total = next(s for s in series if s.loss == "total" and s.stage == "stage1")
    assert total.values.tolist() == [13.8, 6.0, 2.0]

    out = draw_loss_curves(series, 1024, tmp_path / "curves.png", window=2)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = draw_loss_curves(series, 1024, tmp_path / "again.png", window=2)
    assert again.read_bytes() == out.read_bytes()


def test_moving_mean_averages_the_last_values() -> None:
    assert np.allclose(moving_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    assert math.isclose(moving_mean(np.array([4.0]), 50)[0], 4.0)


def test_a_directory_without_losses_is_named(tmp_path: Path) -> None:
    with pytest.raises(LossCurveError, match="train_stage9.*no such loss file"):
        stage_series([tmp_path / "train_stage9"], ["stage9"])
    broken = tmp_path / "train_stage1" / "plots" / "metrics" / "loss"
    broken.mkdir(parents=True)
    (broken / "lm.tsv").write_text("step\tlm\n0\tnot-a-number\n")
    with pytest.raises(LossCurveError, match="lm.tsv: expected columns"):
        stage_series([tmp_path / "train_stage1"], ["stage1"])


def test_the_uniform_guess_is_the_trained_backbones_vocabulary(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"text_config": {"vocab_size": 1031}}))
    assert backbone_vocab_size(tmp_path) == 1031
    with pytest.raises(LossCurveError, match="missing/config.json: no text_config.vocab_size"):
        backbone_vocab_size(tmp_path / "missing")
