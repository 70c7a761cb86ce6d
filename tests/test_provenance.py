"""`endocausal provenance` on the tiny assembled dataset: the chain of one sample, as text and JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from schemas.atomic import sha256_file
from schemas.records import InstanceAnnotation
from schemas.split import SplitDecision
from schemas.tables import read_records
from schemas.vocab import ReviewStatus


@pytest.fixture(scope="module")
def dataset(dataset_project: Path) -> Path:
    return dataset_project / "data/endocausal"


def _provenance(dataset: Path, *args: str):
    raw = dataset.parents[1] / "data/raw"
    return CliRunner().invoke(app, ["provenance", *args, "--dataset", str(dataset), "--raw", str(raw)])


def _sample_with_a_reviewed_proposal(dataset: Path, original: bool) -> tuple[SplitDecision, InstanceAnnotation]:
    """A stride decision whose labels used an instance that corrects a proposal."""
    linked = {
        a.annotation_id: a
        for a in read_records(dataset / "tables/instances.parquet", InstanceAnnotation)
        if a.review_status in (ReviewStatus.ACCEPTED, ReviewStatus.EDITED)
    }
    for d in read_records(dataset / "tables/decisions.parquet", SplitDecision):
        if (d.variant == "original") == original and not d.is_transition:
            for annotation_id in d.source_annotation_ids:
                if annotation_id in linked:
                    return d, linked[annotation_id]
    raise AssertionError("no decision uses a reviewed proposal")


def test_json_chain_of_an_original_sample(dataset: Path):
    d, instance = _sample_with_a_reviewed_proposal(dataset, original=True)
    result = _provenance(dataset, d.episode_id, str(d.step), "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["sample"]["episode_id"] == d.episode_id and doc["sample"]["frame_index"] == d.frame_index
    assert doc["sample"]["labels"]["motion_action"] == d.motion_action and doc["sample"]["split"] == d.split
    files = doc["recording"]["files"]
    assert {f["kind"] for f in files} == {"video", "commands", "metadata"}
    raw = dataset.parents[1] / "data/raw"
    assert all(f["sha256"] == sha256_file(raw / f["path"]) and f["raw_file"].endswith(": ok") for f in files)
    assert [i["annotation_id"] for i in doc["instances"]] == d.source_annotation_ids
    entry = next(i for i in doc["instances"] if i["annotation_id"] == instance.annotation_id)
    assert entry["review"]["review_status"] == instance.review_status
    assert entry["review"]["iou_to_proposal"] == instance.iou_to_proposal
    assert entry["review"]["tool_format"] == instance.source and entry["review"]["reviewer"] == instance.reviewer
    proposal = entry["proposal"]
    assert proposal["proposal_id"] == instance.proposal_id and proposal["backend"] == "classical"
    assert {"model_id", "checkpoint_sha256", "prompt", "score"} <= set(proposal)
    assert entry["hull"]["area"] > 0 and "augmented_hull" not in entry
    event_types = [e["event_type"] for e in doc["events"]]
    assert "usable_view" in event_types and all(e["frame_index"] <= d.frame_index + 3 for e in doc["events"])
    assert doc["rules"]["rule_version"] == d.rule_version and doc["rules"]["params_hash_matches_meta_params"]
    assert doc["rules"]["params"]["tau_a"] == 12  # the project copy's (40 at 320 px wide)
    assert doc["augmentation"] == {"variant": "original"}
    info = json.loads((dataset / "meta/info.json").read_text())
    assert doc["code"]["code_version"] == info["code_version"] and doc["code"]["params_hash"] == info["params_hash"]


def test_augmented_sample_carries_its_transform_and_moved_hulls(dataset: Path):
    d, _ = _sample_with_a_reviewed_proposal(dataset, original=False)
    doc = json.loads(_provenance(dataset, d.episode_id, str(d.step), "--json").output)
    assert doc["augmentation"]["variant"] == d.variant and {"seed", "rotation_deg", "hflip"} <= set(doc["augmentation"])
    assert all(i["augmented_hull"] for i in doc["instances"]), "every hull the labels used, as the variant moved it"
    if d.target_source != "teleop":  # the labels' target is exactly one of the moved hulls of its class
        moved = {i["augmented_hull"]["centroid_x"] for i in doc["instances"] if i["class"] == d.target_source}
        assert d.target_cx in moved
    assert doc["pointmaps"]["views_used"] == 0


def test_point_maps_of_a_geometry_step(dataset: Path):
    decisions = read_records(dataset / "tables/decisions.parquet", SplitDecision)
    d = next(d for d in decisions if d.geometry_available and not d.is_transition)
    doc = json.loads(_provenance(dataset, d.episode_id, str(d.step), "--json").output)
    maps = doc["pointmaps"]
    assert maps["estimator"] == "photometric" and "embedded default" in maps["checkpoint_sha256"]
    assert maps["view_frames"] == d.geometry_frames and maps["views_used"] == len(d.geometry_frames)
    assert len(maps["packed_view_frames"]) == 16 and max(maps["packed_view_frames"]) <= d.frame_index


def test_text_output_and_one_instance(dataset: Path):
    d, instance = _sample_with_a_reviewed_proposal(dataset, original=True)
    text = _provenance(dataset, d.episode_id, str(d.step), "--instance", instance.annotation_id).output
    for section in ("sample:", "recording:", "instances:", "events:", "rules:", "augmentation:", "pointmaps:", "code:"):
        assert f"\n{section}" in f"\n{text}"
    assert text.count("- annotation_id:") == 1 and instance.proposal_id in text

    alone = json.loads(_provenance(dataset, "--instance", instance.annotation_id, "--json").output)
    assert alone["instance"]["annotation_id"] == instance.annotation_id
    assert {"episode_id": d.episode_id, "step": d.step} in [
        {k: u[k] for k in ("episode_id", "step")} for u in alone["used_by"]
    ]


def test_errors_name_what_is_missing(dataset: Path):
    missing = _provenance(dataset, "no-such-episode", "3")
    assert missing.exit_code == 1 and "no episode no-such-episode" in missing.output
    decisions = read_records(dataset / "tables/decisions.parquet", SplitDecision)
    d = next(d for d in decisions if not d.is_transition)
    strides = {(x.episode_id, x.step) for x in decisions if not x.is_transition}
    # an off-stride usable view before the first decision step is a step with only a transition sample
    for t in (t for t in decisions if t.is_transition and (t.episode_id, t.step) not in strides):
        only = _provenance(dataset, t.episode_id, str(t.step))
        assert only.exit_code == 1 and "has only a transition sample (pass --transition)" in only.output
        assert _provenance(dataset, t.episode_id, str(t.step), "--transition").exit_code == 0
    transition = next(t for t in decisions if t.is_transition)
    assert _provenance(dataset, transition.episode_id, str(transition.step), "--transition").exit_code == 0
    out_of_range = _provenance(dataset, d.episode_id, "100000")
    assert out_of_range.exit_code == 1 and f"episode {d.episode_id} has no step 100000 (steps" in out_of_range.output
    unused = _provenance(dataset, d.episode_id, str(d.step), "--instance", "not-an-annotation")
    assert unused.exit_code == 1 and "does not use instance not-an-annotation" in unused.output
    assert _provenance(dataset, d.episode_id).exit_code == 1
