"""SAM 3 proposer: a tiny random Sam3VideoModel from a local directory, through the propose stage."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"  # before huggingface_hub is imported: it reads the flag once

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from annotator.masks import CocoRle, decode_coco_rle
from pipeline.config import ExecutorParams, Params, ProposeParams, load_params
from pipeline.proposers.proposals import make_proposer
from pipeline.proposers.sam3 import FrameObject, Sam3CheckpointError, Sam3Proposer, TrackLinker
from pipeline.stages.ingest import ingest
from pipeline.stages.propose import propose
from schemas.atomic import sha256_tree
from schemas.records import Proposal
from schemas.tables import read_records
from schemas.vocab import InstanceClass, ProposerBackend
from tests.tiny_models import build_tiny_sam3_video

REPO = Path(__file__).resolve().parents[1]
FRAMES, WIDTH, HEIGHT = 7, 96, 80
CHUNK = 3  # 7 frames: chunks of 3, 3 and 1, so two chunk boundaries


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_sam3_video(tmp_path_factory.mktemp("sam3") / "tiny-sam3")


def _params(checkpoint: Path, **sam3: object) -> Params:
    loaded = load_params(REPO / "params.yaml")
    settings = {"checkpoint": str(checkpoint), "score_threshold": 0.0, "chunk_frames": CHUNK, "device": "cpu", **sam3}
    section = loaded.propose.model_copy(
        update={"backend": ProposerBackend.SAM3, "sam3": loaded.propose.sam3.model_copy(update=settings)}
    )
    return loaded.model_copy(update={"executor": ExecutorParams(workers=1), "propose": section})


def _frames() -> list[np.ndarray]:
    base = np.random.default_rng(3).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    return [np.roll(base, 2 * i, axis=1) for i in range(FRAMES)]


def test_propose_stage_end_to_end(
    checkpoint: Path, write_recording: Callable[..., Path], raw_root: Path, tmp_path: Path
) -> None:
    write_recording("r00", frames=FRAMES, width=WIDTH, height=HEIGHT)
    params = _params(checkpoint)
    ingest(raw_root, tmp_path / "ingest", params.ingest, params.executor)
    runs = []
    for run in ("a", "b"):
        out = tmp_path / run / "proposals.parquet"
        count = propose(tmp_path / "ingest" / "recordings.parquet", raw_root, out, params.propose, params.executor)
        runs.append(read_records(out, Proposal))
        assert count == len(runs[-1]) > 0

    proposals = runs[0]
    prompts, digest = {p.value for p in params.propose.prompts}, sha256_tree(checkpoint)
    assert {p.frame_index for p in proposals} == set(range(FRAMES))  # every frame, across chunks
    assert len({(p.frame_index, p.track_id) for p in proposals}) == len(proposals)
    for p in proposals:
        assert p.backend is ProposerBackend.SAM3 and p.model_id == params.propose.sam3.model_id
        assert p.checkpoint_sha256 == digest
        assert p.instance_class.value in prompts and p.prompt == p.instance_class.value
        mask = decode_coco_rle(CocoRle(p.mask_rle, p.mask_height, p.mask_width))
        assert mask.shape == (HEIGHT, WIDTH) and int(mask.sum()) == p.area >= params.propose.min_area_px
        assert 0 <= p.score <= 1
    classes_of_track = {(p.track_id, p.instance_class) for p in proposals}
    assert len({track for track, _ in classes_of_track}) == len(classes_of_track)  # one class per track
    assert runs[0] == runs[1]


def test_thresholds_apply_to_the_output(checkpoint: Path) -> None:
    def run(**sam3: object) -> dict[tuple[int, int], np.ndarray]:
        proposer = make_proposer(_params(checkpoint, **sam3).propose)
        return {(p.frame_index, p.track_id): p.mask for p in proposer.propose(iter(_frames()), 3)}

    # The random model's mask logits lie within a few hundredths of 0: cut just below and at 0.5.
    loose, strict = run(mask_threshold=0.49), run(mask_threshold=0.5)
    assert loose.keys() == strict.keys() and loose
    assert all(not (strict[key] & ~loose[key]).any() for key in loose)  # a higher cut keeps a subset
    assert sum(m.sum() for m in strict.values()) < sum(m.sum() for m in loose.values())
    assert run(score_threshold=1.0) == {}


def test_every_frame_is_emitted_in_order_through_the_hotstart_buffer(checkpoint: Path) -> None:
    proposer = make_proposer(_params(checkpoint, chunk_frames=4).propose)
    assert isinstance(proposer, Sam3Proposer)
    proposer.model.hotstart_delay = 3  # outputs lag 3 frames; each chunk (4 frames, then 1) must flush
    frames = [p.frame_index for p in proposer.propose(iter(_frames()), 5)]
    assert frames == sorted(frames) and set(frames) == set(range(5))


def _object(object_id: int, cls: InstanceClass, columns: slice) -> FrameObject:
    mask = np.zeros((8, 8), dtype=bool)
    mask[:, columns] = True
    return FrameObject(object_id, cls, mask, 0.9)


def test_track_linker_continues_tracks_across_sessions() -> None:
    linker = TrackLinker(min_iou=0.5)
    linker.new_session()
    first = [_object(0, InstanceClass.POLYP, slice(0, 4)), _object(1, InstanceClass.LUMEN, slice(4, 8))]
    assert linker.assign(first) == [0, 1]
    assert linker.assign(first[:1]) == [0]
    linker.new_session()  # SAM restarts its ids; object 5 overlaps the polyp but is another class
    second = [_object(0, InstanceClass.POLYP, slice(1, 4)), _object(5, InstanceClass.ULCER, slice(0, 4))]
    assert linker.assign(second) == [0, 2]
    linker.new_session()
    assert linker.assign([_object(0, InstanceClass.POLYP, slice(3, 8))]) == [3]  # IoU 1/7: a new track


def _other_model(root: Path) -> Path:
    (root / "config.json").write_text('{"model_type": "bert"}')
    return root


@pytest.mark.parametrize(
    "make", [lambda root: root / "absent", lambda root: root, _other_model], ids=["missing", "empty", "other-model"]
)
def test_bad_checkpoint_directory_is_named(tmp_path: Path, make: Callable[[Path], Path]) -> None:
    directory = make(tmp_path)
    params = ProposeParams(backend=ProposerBackend.SAM3).model_copy(
        update={"sam3": ProposeParams().sam3.model_copy(update={"checkpoint": str(directory)})}
    )
    with pytest.raises(Sam3CheckpointError, match="propose.sam3.checkpoint") as error:
        make_proposer(params)
    assert str(directory) in str(error.value)
