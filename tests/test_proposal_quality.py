"""Proposal quality: the matching rule, the simulator regression floors, the real-data figure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import Params, load_params
from pipeline.proposers.proposals import make_proposer, recording_proposals
from pipeline.stages.sample import write_sample
from pipeline.tools.proposal_quality import (
    classical_polyp_mask,
    mean_by_dataset,
    real_pairs,
    real_polyp_ious,
    score_frame,
    simulator_quality,
)
from schemas.records import Proposal, RecordingMetadata
from schemas.tables import read_records, write_table
from schemas.vocab import InstanceClass, ProposerBackend
from tests.review_fixtures import proposal

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
needs_realdata = pytest.mark.skipif(
    not (REALDATA / "MANIFEST.csv").is_file(), reason=f"real frames not found at {REALDATA} (../shared/realdata)"
)

# Classical backend on the 2-recording 160x128 sample below; measured with the mesh
# rasteriser and teleop lapses at 0.05: lumen 0.375, stenosis 0.310, polyp 0.391, ulcer 0.195
# (lapses at 0.03: 0.491, 0.336, 0.239, 0.214; the ray marcher: 0.407, 0.387, 0.280, 0.165).
# Two recordings are a small sample: a change of the operator or of the pixels moves each
# class by up to 0.15. The floors sit under all of these and catch a broken proposer.
FLOORS = {InstanceClass.LUMEN: 0.33, InstanceClass.STENOSIS: 0.27, InstanceClass.POLYP: 0.2, InstanceClass.ULCER: 0.14}

POLYP, ULCER = InstanceClass.POLYP, InstanceClass.ULCER


def _box(y0: int, y1: int, x0: int, x1: int, shape=(20, 20)) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[y0:y1, x0:x1] = True
    return mask


def test_each_instance_takes_its_best_proposal_of_its_class():
    truth = [(POLYP, _box(0, 10, 0, 10)), (POLYP, _box(12, 20, 12, 20)), (ULCER, _box(0, 4, 14, 18))]
    proposals = [
        (POLYP, _box(0, 10, 0, 5)),
        (POLYP, _box(0, 10, 0, 10)),
        (ULCER, _box(12, 20, 12, 20)),
        (ULCER, _box(15, 19, 0, 4)),
    ]
    tallies = score_frame(truth, proposals, fp_iou=0.1)
    polyp, ulcer = tallies[POLYP], tallies[ULCER]
    assert (polyp.instances, polyp.mean_iou) == (2, 0.5), "the second polyp is missed: IoU 0"
    assert (polyp.proposals, polyp.false_positives) == (2, 0)
    assert (ulcer.instances, ulcer.mean_iou) == (1, 0.0), "a proposal of another class does not count"
    assert (ulcer.proposals, ulcer.fp_rate) == (2, 1.0)


def _proposal(recording: str, frame: int, track: int, cls: InstanceClass, mask: np.ndarray) -> Proposal:
    return proposal(mask, frame, track, cls, recording, 0.5)


def test_simulator_quality_reads_instance_maps(tmp_path):
    ids = np.zeros((2, 20, 20), np.uint8)
    ids[0][_box(0, 10, 0, 10)] = 3
    ids[1][_box(0, 10, 0, 10)] = 3
    ids[1][_box(15, 17, 15, 17)] = 5  # 4 px: under min_area, not counted
    table = json.dumps(
        [{"instance_id": 3, "class": "polyp", "index": 0}, {"instance_id": 5, "class": "ulcer", "index": 0}]
    )
    (tmp_path / "r").mkdir()
    np.savez_compressed(tmp_path / "r" / "instances.npz", instances=ids, table=np.array(table))
    proposals = [_proposal("r", 0, 0, POLYP, _box(0, 10, 0, 10)), _proposal("r", 1, 1, ULCER, _box(0, 5, 0, 5))]
    result = simulator_quality(proposals, tmp_path, min_area=10, fp_iou=0.1)[ProposerBackend.CLASSICAL]
    assert (result[POLYP].instances, result[POLYP].mean_iou) == (2, 0.5)
    assert (result[ULCER].instances, result[ULCER].proposals, result[ULCER].false_positives) == (0, 1, 1)


@pytest.fixture(scope="module")
def proposed(tmp_path_factory) -> tuple[Path, Path, Params]:
    """A 2-recording 160x128 sample, its classical proposals through the stage code, as Parquet."""
    root = tmp_path_factory.mktemp("quality")
    base = load_params("params.yaml")
    params = base.model_copy(
        update={"sample": base.sample.model_copy(update={"recordings": 2, "width": 160, "height": 128})}
    )
    write_sample(params, root / "raw", root / "ann", root / "gt")
    proposals = []
    for directory in sorted((root / "raw").iterdir()):
        meta = RecordingMetadata.model_validate_json((directory / "metadata.json").read_text())
        proposals += recording_proposals(make_proposer(params.propose), meta, directory / "video.mp4", params.propose)
    write_table(proposals, Proposal, root / "proposals.parquet")
    return root / "proposals.parquet", root / "gt", params


def test_classical_simulator_iou_stays_above_its_floors(proposed):
    table, groundtruth, params = proposed
    result = simulator_quality(read_records(table, Proposal), groundtruth, params.propose.min_area_px, 0.1)
    tallies = result[ProposerBackend.CLASSICAL]
    measured = {cls: round(tallies[cls].mean_iou, 3) for cls in FLOORS}
    assert all(tallies[cls].instances > 0 for cls in FLOORS), measured
    assert all(measured[cls] >= floor for cls, floor in FLOORS.items()), measured


@needs_realdata
def test_real_polyp_iou_runs_on_real_frames():
    pairs = real_pairs(REALDATA)
    assert {p.dataset for p in pairs} == {"kvasir-seg", "cvc-clinicdb"}
    few = [p for name in ("kvasir-seg", "cvc-clinicdb") for p in pairs if p.dataset == name][::9]
    detect = classical_polyp_mask(load_params("params.yaml").propose.classical)
    scores = list(real_polyp_ious(few, detect))
    assert len(scores) == len(few) and all(0 <= iou <= 1 for _, iou in scores)
    means = mean_by_dataset(scores)
    assert set(means) == {"kvasir-seg", "cvc-clinicdb"}


@needs_realdata
def test_cli_prints_both_figures(proposed):
    table, groundtruth, _ = proposed
    result = CliRunner().invoke(
        app,
        [
            "proposals",
            "quality",
            "--proposals",
            str(table),
            "--groundtruth",
            str(groundtruth),
            "--realdata",
            str(REALDATA),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "backend classical" in result.output and "stenosis" in result.output
    assert "kvasir-seg" in result.output and "cvc-clinicdb" in result.output
