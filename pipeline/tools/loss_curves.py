"""``endocausal loss-curves``: the training losses of the two stages as one picture (PNG).

dvclive writes one TSV per loss and stage (``metrics/<stage>/plots/metrics/loss/<name>.tsv``:
a ``step`` column and the loss). ``dvc plots show`` draws them as HTML; this draws the LM
and total losses of stage 1 and stage 2 on one step axis (stage 2 after stage 1), each raw
and as a moving mean, with ln(vocabulary) marked: the LM loss of a uniform guess.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError

LOSSES = ("lm", "total")


class LossCurveError(EndoCausalError):
    """A training-metrics directory lacks a loss file or holds a malformed one."""


@dataclass(frozen=True)
class LossSeries:
    """One loss of one stage: steps (offset onto the shared axis) and values."""

    stage: str
    loss: str
    steps: np.ndarray
    values: np.ndarray


def read_loss(metrics_dir: Path, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps and values of ``loss`` in a dvclive directory (``plots/metrics/loss/<loss>.tsv``)."""
    path = metrics_dir / "plots" / "metrics" / "loss" / f"{loss}.tsv"
    if not path.is_file():
        raise LossCurveError(f"{path}: no such loss file (is {metrics_dir} a training stage's metrics?)")
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle, delimiter="\t"))
    try:
        steps = np.array([int(row["step"]) for row in rows], dtype=np.int64)
        values = np.array([float(row[loss]) for row in rows], dtype=np.float64)
    except (KeyError, ValueError) as error:
        raise LossCurveError(f"{path}: expected columns 'step' and '{loss}' with numbers ({error})") from error
    return steps, values


def backbone_vocab_size(checkpoint: Path) -> int:
    """The text vocabulary of the backbone the stages trained (``config.json``'s ``text_config``):
    the tiny backbone's may exceed ``train.tiny.vocab_size``, a real checkpoint's is its own."""
    path = checkpoint / "config.json"
    try:
        return int(json.loads(path.read_text())["text_config"]["vocab_size"])
    except (OSError, KeyError, ValueError) as error:
        raise LossCurveError(f"{path}: no text_config.vocab_size to mark ln(vocabulary) with ({error})") from error


def stage_series(metrics_dirs: Sequence[Path], names: Sequence[str]) -> list[LossSeries]:
    """Each stage's losses, its steps continuing where the stage before it ended."""
    series: list[LossSeries] = []
    offset = 0
    for metrics_dir, name in zip(metrics_dirs, names, strict=True):
        last = offset
        for loss in LOSSES:
            steps, values = read_loss(metrics_dir, loss)
            series.append(LossSeries(name, loss, steps + offset, values))
            if steps.size:
                last = max(last, offset + int(steps.max()) + 1)
        offset = last
    return series


def moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last ``window`` values (fewer at the start)."""
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(1, values.size + 1)
    start = np.maximum(index - window, 0)
    return (cumulative[index] - cumulative[start]) / (index - start)


def draw_loss_curves(series: Sequence[LossSeries], vocab_size: int, out: Path, window: int = 50) -> Path:
    """Write the PNG: one panel per loss, stages in turn, log scale, ln(vocab) on the LM panel."""
    figure = Figure(figsize=(10, 3.6), dpi=100)
    axes = figure.subplots(1, len(LOSSES))
    for axis, loss in zip(axes, LOSSES, strict=True):
        for index, item in enumerate(s for s in series if s.loss == loss):
            colour = f"C{index}"
            axis.plot(item.steps, item.values, color=colour, alpha=0.25, linewidth=0.6)
            axis.plot(item.steps, moving_mean(item.values, window), color=colour, label=f"{item.stage}")
        if loss == "lm":
            axis.axhline(math.log(vocab_size), color="grey", linestyle="--", linewidth=0.8)
            axis.annotate(f"ln({vocab_size}): uniform guess", (0.02, 0.86), xycoords="axes fraction", fontsize=8)
        axis.set_yscale("log")
        axis.set_xlabel("training step (stage 2 after stage 1)")
        axis.set_title(f"{loss} loss (per step; line: mean of {window})", fontsize=10)
        axis.legend(fontsize=8, loc="upper right")
    figure.tight_layout()
    with atomic_path(out) as tmp:
        figure.savefig(tmp, format="png", metadata={"Software": None})
    return out
