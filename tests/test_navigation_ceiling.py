"""The navigation-state ceiling: a lookup from what a perfect reader of the prompt knows."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from pipeline.tools.navigation_ceiling import BIN_NAMES, ceiling, decision_keys, navigation_ceiling
from tests.test_assemble import built

__all__ = ["built"]
PROMPT = (64, 96)


def test_the_lookup_is_at_least_as_good_as_each_coarser_one_on_its_own_split(built):
    dataset = built / "data/endocausal"
    result = navigation_ceiling(dataset, 4, 4, PROMPT, "train", "train")
    values = list(result["ceilings"].values())
    assert result["majority_state"] <= values[0] <= values[1] <= values[2] <= 100.0
    decisions = pd.read_parquet(dataset / "tables/decisions.parquet")
    stride = decisions[~decisions.is_transition & (decisions.variant == "original")]
    by_state = stride.groupby("reconstruction_state_prev").navigation_state.agg(lambda s: s.value_counts().max())
    assert values[0] == round(100 * by_state.sum() / len(stride), 2), "the majority state per reconstruction state"
    assert result["decisions"] == len(stride) == sum(sum(c.values()) for c in result["states_by_opening_area"].values())
    assert set(result["states_by_opening_area"]) <= set(BIN_NAMES)


def test_history_frames_are_the_previous_decisions_padded_with_the_first(built):
    tables = built / "data/endocausal/tables"
    keys = decision_keys(
        pd.read_parquet(tables / "decisions.parquet"), pd.read_parquet(tables / "hulls.parquet"), 2, 4, PROMPT
    )
    for _, episode in keys.groupby("episode_id"):
        episode = episode.sort_values("step")
        assert episode.back1.iloc[0] == episode.back2.iloc[0] == episode.now.iloc[0]
        assert (episode.back1.iloc[1:].to_numpy() == episode.now.iloc[:-1].to_numpy()).all()
    assert (keys.now > 0).any() and (keys.now == 0).any(), "the sample shows the opening in some frames, not all"


def test_a_policy_that_names_its_labels_targets_is_right_in_every_area_bin(built, tmp_path):
    dataset = built / "data/endocausal"
    decisions = pd.read_parquet(dataset / "tables/decisions.parquet")
    stride = decisions[~decisions.is_transition & (decisions.variant == "original")]
    predictions = tmp_path / "predictions.jsonl"
    predictions.write_text(
        "".join(
            json.dumps(
                {"episode_id": d.episode_id, "step": int(d.step), "text": f"<reasoning>{d.reasoning}</reasoning>"}
            )
            + "\n"
            for d in stride.itertuples()
        )
    )
    named = navigation_ceiling(dataset, 4, 4, PROMPT, "train", "train", predictions)["named_target_by_opening_area"]
    assert sum(b["decisions"] for b in named.values()) == len(stride)
    assert {b["named_right"] for b in named.values()} == {100.0}
    assert named["not in view"]["named_stenosis"] == 0.0, "without the opening in view no label names it"
    with pytest.raises(ValueError, match="no decisions in the scored split"):
        ceiling(decision_keys(decisions, pd.read_parquet(dataset / "tables/hulls.parquet"), 0, 4, PROMPT),
                ["now"], "train", "test")  # fmt: skip
