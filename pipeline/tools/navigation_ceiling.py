"""How much of the navigation state a policy's input holds: a ceiling for its open-loop score.

The navigation state changes at annotated events (SPEC rule 6), not at what a frame shows, so
even a perfect reader of the prompt cannot always tell it. This measures how far such a reader
gets: a lookup table from what it would know, the stenosis opening's reviewed area in the
prompt image's pixels (binned) in the current frame and in each history frame, and the
executed reconstruction state, to the most common navigation state of the fitting split's
decisions with that key; scored on another split's decisions. A key the fitting split never
had gets its overall majority. With a policy's ``predictions.jsonl`` it also gives, per area
bin, how often the policy's observation names the target its label names.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.rules.output_format import parse_output
from pipeline.rules.reasoning import named_target
from schemas.vocab import InstanceClass

AREA_BINS_PX = (1.0, 4.0, 16.0, 64.0)  # bin edges of the opening's area, prompt-image pixels (0: not in view)
BIN_NAMES = ("not in view", "under 1 px", "1-4 px", "4-16 px", "16-64 px", "64 px or more")


def _opening_bins(decisions: pd.DataFrame, opening_px: pd.Series, frames: pd.Series, scale: np.ndarray) -> np.ndarray:
    """The area bin (index into BIN_NAMES) of the stenosis opening in ``frames`` of each
    decision's recording: ``opening_px`` (full-size pixels by recording and frame) times
    ``scale`` (per decision)."""
    key = pd.MultiIndex.from_arrays(
        [decisions.recording_id.to_numpy(), frames.to_numpy()], names=opening_px.index.names
    )
    px = opening_px.reindex(key).fillna(0.0).to_numpy() * scale
    return np.where(px > 0, 1 + np.searchsorted(AREA_BINS_PX, px, side="right"), 0)


def decision_keys(
    decisions: pd.DataFrame, hulls: pd.DataFrame, history: int, stride: int, prompt_size: tuple[int, int]
) -> pd.DataFrame:
    """Per stride decision of an original episode: its split, navigation state, label
    reasoning, executed reconstruction state and the opening's area bin now (``now``) and
    ``history`` decision frames back (``back1`` ...; before the episode's first decision, its
    first frame, as the prompt pads it)."""
    d = decisions[~decisions.is_transition & (decisions.variant == "original")].reset_index(drop=True)
    height, width = prompt_size
    scale = (height * width / (d.image_width * d.image_height)).to_numpy()
    opening = hulls[hulls.instance_class == InstanceClass.STENOSIS.value]
    opening_px = opening.groupby(["recording_id", "frame_index"]).area.sum()
    first = d.groupby("episode_id").frame_index.transform("min")
    keys = pd.DataFrame(
        {
            "episode_id": d.episode_id,
            "step": d.step,
            "split": d.split,
            "navigation_state": d.navigation_state,
            "reasoning": d.reasoning,
            "reconstruction": d.reconstruction_state_prev,
            "now": _opening_bins(d, opening_px, d.frame_index, scale),
        }
    )
    for back in range(1, history + 1):
        keys[f"back{back}"] = _opening_bins(d, opening_px, np.maximum(d.frame_index - stride * back, first), scale)
    return keys


def ceiling(keys: pd.DataFrame, columns: list[str], fit_split: str, score_split: str) -> float:
    """Accuracy (%) on ``score_split`` of the lookup from ``columns`` to ``fit_split``'s majority state."""
    fit, score = keys[keys.split == fit_split], keys[keys.split == score_split]
    if fit.empty or score.empty:
        raise ValueError(f"no decisions in the {'fitting' if fit.empty else 'scored'} split")
    majority = fit.groupby(columns).navigation_state.agg(lambda s: s.value_counts().sort_index().idxmax())
    fallback = fit.navigation_state.value_counts().sort_index().idxmax()
    looked_up = score.merge(majority.rename("predicted").reset_index(), on=columns, how="left")
    predicted = looked_up.predicted.fillna(fallback)
    return round(100 * float((predicted == looked_up.navigation_state).mean()), 2)


def navigation_ceiling(
    dataset: Path,
    history: int,
    stride: int,
    prompt_size: tuple[int, int],
    fit_split: str = "train",
    score_split: str = "test",
    predictions: Path | None = None,
) -> dict[str, Any]:
    """The ceilings, from the reconstruction state alone up to the opening's area in every
    frame the prompt shows, and the area bins' share of each navigation state; with
    ``predictions``, the observation's named target per area bin."""
    tables = dataset / "tables"
    keys = decision_keys(
        pd.read_parquet(tables / "decisions.parquet"), pd.read_parquet(tables / "hulls.parquet"),
        history, stride, prompt_size,
    )  # fmt: skip
    frames = ["now"] + [f"back{b}" for b in range(1, history + 1)]
    inputs = {
        "executed reconstruction state": ["reconstruction"],
        "+ the opening's area now": ["reconstruction", "now"],
        f"+ the opening's area in the {history} history frames": ["reconstruction", *frames],
    }
    scored = keys[keys.split == score_split]
    result: dict[str, Any] = {
        "fit_split": fit_split,
        "score_split": score_split,
        "decisions": len(scored),
        "majority_state": ceiling(keys.assign(all=0), ["all"], fit_split, score_split),
        "ceilings": {name: ceiling(keys, columns, fit_split, score_split) for name, columns in inputs.items()},
        "states_by_opening_area": {
            BIN_NAMES[b]: scored[scored.now == b].navigation_state.value_counts().sort_index().to_dict()
            for b in range(len(BIN_NAMES))
            if (scored.now == b).any()
        },
    }
    if predictions is not None:
        result["named_target_by_opening_area"] = _named_by_area(scored, predictions)
    return result


def _named_by_area(scored: pd.DataFrame, predictions: Path) -> dict[str, dict[str, Any]]:
    """Per area bin: decisions, and how often the policy's observation names its label's target."""
    rows = [json.loads(line) for line in predictions.read_text().splitlines() if line.strip()]
    said = pd.DataFrame(
        {
            "episode_id": [r["episode_id"] for r in rows],
            "step": [r["step"] for r in rows],
            "predicted": [named_target(parse_output(r["text"]).reasoning or "") for r in rows],
        }
    )
    joined = scored.merge(said, on=["episode_id", "step"])
    if joined.empty:
        raise ValueError(f"{predictions}: no prediction matches a decision of the {scored.split.iloc[0]} split")
    joined["label"] = joined.reasoning.map(named_target)
    return {
        BIN_NAMES[b]: {
            "decisions": int((joined.now == b).sum()),
            "named_right": round(100 * float((group.label == group.predicted).mean()), 2),
            "named_stenosis": round(100 * float((group.predicted == "stenosis").mean()), 2),
        }
        for b, group in joined.groupby("now")
    }
