"""The training loader over a tiny assembled dataset."""

from __future__ import annotations

import shutil

import numpy as np
import torch
from torch.utils.data import DataLoader

from pipeline.core.augment import AugmentTransform
from pipeline.rules.point_map_pack import pack_point_maps
from schemas.augment import AugmentVariant
from schemas.tables import read_records
from tests.test_assemble import built
from training.dataset import EndoCausalDataset

__all__ = ["built"]


def test_sample_fields_shapes_and_dtypes(built):
    dataset = EndoCausalDataset(built / "data/endocausal", "train", history=4)
    sample = dataset[0]
    assert sample["image"].dtype == torch.uint8 and sample["image"].shape == (3, 80, 96)
    assert sample["history"].shape == (4, 3, 80, 96) and sample["history"].dtype == torch.uint8
    assert sample["clip"].shape == (4, 16, 112, 112) and sample["clip"].dtype == torch.float32
    assert isinstance(sample["instruction"], str) and sample["instruction"]
    for name in ("navigation_state", "motion_action", "safety_constraint", "opening_shape", "reconstruction_action"):
        assert isinstance(sample[name], int)
    assert isinstance(sample["reasoning"], str) and isinstance(sample["write_polyp"], bool)
    assert isinstance(sample["report_stenosis_present"], bool)


def test_history_repeats_the_earliest_frame(built):
    dataset = EndoCausalDataset(built / "data/endocausal", "train", history=4)
    first = next(d for d in dataset.decisions if not d.is_transition)
    assert dataset.history_frames(first) == [first.frame_index] * 4
    steps = dataset.steps[first.episode_id]
    second = next(d for d in dataset.decisions if d.episode_id == first.episode_id and d.frame_index == steps[1])
    assert dataset.history_frames(second) == [steps[0]] * 4
    later = next(d for d in dataset.decisions if d.episode_id == first.episode_id and d.frame_index == steps[6])
    assert dataset.history_frames(later) == steps[2:6]


def test_augmented_image_is_the_transformed_original(built):
    root = built / "data/endocausal"
    dataset = EndoCausalDataset(root, "train", history=4)
    index = next(i for i, d in enumerate(dataset.decisions) if d.variant != "original")
    decision = dataset.decisions[index]
    variant = read_records(
        root / "tables/augment_variants.parquet", AugmentVariant, {"episode_id": decision.episode_id}
    )
    file, row = dataset.frames[decision.recording_id, decision.frame_index]
    original = np.load(root / file)[row]
    expected = AugmentTransform.from_record(variant[0]).image(original)
    assert np.array_equal(dataset[index]["image"].permute(1, 2, 0).numpy(), expected)


def test_clip_packs_the_maps_of_the_decisions_geometry_frames(built):
    root = built / "data/endocausal"
    datasets = [EndoCausalDataset(root, s, history=4) for s in ("train", "val", "test")]
    dataset, index = next((ds, i) for ds in datasets for i, d in enumerate(ds.decisions) if len(d.geometry_frames) > 1)
    decision = dataset.decisions[index]
    views = [dataset.views[decision.episode_id, f] for f in decision.geometry_frames]
    assert all(v.frame_index <= decision.frame_index for v in views)
    maps = np.load(root / "pointmaps" / views[0].file)
    clip = dataset[index]["clip"].numpy()
    expected = pack_point_maps([maps[v.index_in_file] for v in views]).astype(np.float32)
    assert np.array_equal(clip, expected) and np.array_equal(clip[:, -1], expected[:, -1])
    off = next(i for i, d in enumerate(dataset.decisions) if not d.geometry_available)
    assert not dataset[off]["clip"].any()


def test_a_two_worker_loader_iterates(built):
    dataset = EndoCausalDataset(built / "data/endocausal", "train", history=4)
    loader = DataLoader(dataset, batch_size=8, num_workers=2)
    batches = [batch for _, batch in zip(range(3), loader)]
    assert len(batches) == 3 and batches[0]["image"].shape == (8, 3, 80, 96)


def test_episode_chunks_keep_frame_order_and_add_transitions(built):
    dataset = EndoCausalDataset(built / "data/endocausal", "train", history=2, image_size=(32, 64))
    stride = dataset.episode_chunks(5, transitions=False)
    every = dataset.episode_chunks(5, transitions=True)
    rows = [i for episode in every for chunk in episode for i in chunk]
    assert sorted(rows) == list(range(len(dataset))), "with transitions every decision is in one chunk"
    for episode in stride:
        flat = [i for chunk in episode for i in chunk]
        assert all(len(chunk) <= 5 for chunk in episode) and all(len(chunk) == 5 for chunk in episode[:-1])
        assert not any(dataset.decisions[i].is_transition for i in flat)
        frames = [dataset.decisions[i].frame_index for i in flat]
        assert frames == sorted(frames) and len({dataset.decisions[i].episode_id for i in flat}) == 1
    chunk = stride[0][1]
    together = dataset.samples(chunk)
    for index, sample in zip(chunk, together):
        alone = dataset[index]
        assert sample["image"].shape == (3, 32, 64) and sample["history"].shape == (2, 3, 32, 64)
        assert torch.equal(sample["image"], alone["image"]) and torch.equal(sample["history"], alone["history"])
        assert sample["needs_review"] == dataset.decisions[index].needs_review and not sample["is_transition"]
    assert EndoCausalDataset(built / "data/endocausal", "train", history=0)[0]["history"].shape[0] == 0


def test_written_augmented_frames_are_read_and_equal_the_rendered_ones(built, tmp_path):
    """augment.write_frames: assemble carries the pre-rendered files and the loader reads them."""
    from pipeline.audit.run import audit
    from pipeline.config import load_params
    from pipeline.core.augment import write_frames
    from pipeline.stages.assemble import Inputs, assemble
    from schemas.records import Decision
    from schemas.tables import write_table

    data = built / "data"
    augment = tmp_path / "augment"
    shutil.copytree(data / "augment", augment)
    variants = read_records(augment / "variants.parquet", AugmentVariant)
    decisions = read_records(augment / "decisions.parquet", Decision)
    written = []
    for v in variants:
        steps = sorted(d.frame_index for d in decisions if d.episode_id == v.episode_id and not d.is_transition)
        path = f"frames/{v.episode_id}.npy"
        write_frames(
            data / "raw" / v.recording_id / "video.mp4", AugmentTransform.from_record(v), steps, augment / path
        )
        written.append(v.model_copy(update={"frames_path": path}))
    write_table(written, AugmentVariant, augment / "variants.parquet")
    inputs = Inputs(
        *(data / name for name in ("ingest", "raw", "review", "labels", "split")),
        augment,
        data / "pointmaps",
        data / "proposals",
    )
    assemble(inputs, tmp_path / "endocausal", load_params(built / "params.yaml"), project=built)

    on_disk = EndoCausalDataset(tmp_path / "endocausal", "train", history=4)
    rendered = EndoCausalDataset(built / "data/endocausal", "train", history=4)
    assert on_disk.written and set(on_disk.written) == set(on_disk.transforms)
    checked = 0
    for d in on_disk.decisions:
        if d.variant != "original":
            assert np.array_equal(on_disk.frame(d, d.frame_index), rendered.frame(d, d.frame_index))
            checked += 1
    assert checked and any(d.is_transition and d.variant != "original" for d in on_disk.decisions)
    cached = EndoCausalDataset(tmp_path / "endocausal", "train", history=4, frame_cache=tmp_path / "cache")
    rows = [i for episode in cached.episode_chunks(9, transitions=True) for chunk in episode[:2] for i in chunk]
    _assert_same_samples(cached.samples(rows), rendered.rendered_samples(rows))
    params = load_params(built / "params.yaml")
    assert not audit(tmp_path / "endocausal", data / "raw", params).violations
    tampered = np.load(tmp_path / "endocausal" / written[0].frames_path)
    tampered[1, 0, 0] ^= 1
    np.save(tmp_path / "endocausal" / written[0].frames_path, tampered)
    (violation,) = audit(tmp_path / "endocausal", data / "raw", params).violations
    assert (violation.episode, violation.field, violation.found) == (
        written[0].episode_id,
        "frames_path",
        "other pixels",
    )


def _assert_same_samples(fast: list[dict], reference: list[dict]) -> None:
    assert len(fast) == len(reference)
    for a, b in zip(fast, reference):
        assert a.keys() == b.keys()
        for name, value in b.items():
            if isinstance(value, torch.Tensor):
                assert a[name].dtype == value.dtype and torch.equal(a[name], value), name
            else:
                assert a[name] == value and type(a[name]) is type(value), name


def test_frame_cache_samples_equal_the_reference_paths(built, tmp_path):
    """The fast path (frames gathered from the FrameCache, kept clips) gives exactly the reference
    path's samples (each frame rendered by AugmentTransform.image and resized per sample), original
    and augmented, stride and transition, at the policy's size and at full size."""
    root = built / "data/endocausal"
    for size in ((32, 64), None):
        fast = EndoCausalDataset(root, "train", history=3, image_size=size, frame_cache=tmp_path)
        reference = EndoCausalDataset(root, "train", history=3, image_size=size)
        chunks = [chunk for episode in fast.episode_chunks(7, transitions=True) for chunk in episode]
        assert {fast.decisions[i].variant for c in chunks for i in c} > {"original"}
        for chunk in [*chunks, *reversed(chunks)]:  # the second pass meets clips kept by the first
            _assert_same_samples(fast.samples(chunk), reference.rendered_samples(chunk))
        _assert_same_samples(fast.samples(chunks[3][1:3]), reference.samples(chunks[3][1:3]))
    assert len(list(tmp_path.glob("frames-train-*.npy"))) == 2


def test_frame_cache_is_built_once_and_read_by_the_loader_workers(built, tmp_path):
    root = built / "data/endocausal"
    first = EndoCausalDataset(root, "train", history=4, image_size=(32, 64), frame_cache=tmp_path)
    assert first.cache is not None
    path, written = first.cache.path, first.cache.path.stat().st_mtime_ns
    again = EndoCausalDataset(root, "train", history=2, image_size=(32, 64), frame_cache=tmp_path)
    assert again.cache is not None and again.cache.path == path and path.stat().st_mtime_ns == written
    chunks = [chunk for episode in first.episode_chunks(5, transitions=False) for chunk in episode][:6]

    class Chunks(torch.utils.data.Dataset):
        def __len__(self):
            return len(chunks)

        def __getitem__(self, index):
            return first.samples(chunks[index])

    loaded = list(DataLoader(Chunks(), batch_size=None, num_workers=2, collate_fn=lambda batch: batch))
    for rows, batch in zip(chunks, loaded, strict=True):
        _assert_same_samples(batch, first.rendered_samples(rows))
    assert [p.name for p in tmp_path.iterdir()] == [path.name], "no temporary file is left"


def test_building_the_frame_cache_leaves_the_global_rng_alone(built, tmp_path):
    """A training run that builds the cache draws the same random numbers as one that finds it."""
    root = built / "data/endocausal"
    torch.manual_seed(7)
    EndoCausalDataset(root, "train", history=1, image_size=(32, 64), frame_cache=tmp_path)
    after_build = torch.rand(4)
    torch.manual_seed(7)
    EndoCausalDataset(root, "train", history=1, image_size=(32, 64), frame_cache=tmp_path)
    assert torch.equal(torch.rand(4), after_build)
    assert len(list(tmp_path.glob("frames-train-*.npy"))) == 1


def test_bench_loader_times_both_paths_on_training_batches(built, tmp_path):
    """The benchmark runs and reports both paths and their ratio (its timings are printed, never asserted)."""
    from schemas.vocab import Split
    from training.loader_bench import bench_loader, training_batches

    root = built / "data/endocausal"
    dataset = EndoCausalDataset(root, "train", history=2)
    batches = training_batches(dataset, 4, 1, 1, 40)
    assert len(batches) == 40 and all(len({dataset.decisions[i].episode_id for i in b}) == 1 for b in batches)
    side_by_side = training_batches(dataset, 4, 6, 3, 10)
    assert max(len({dataset.decisions[i].episode_id for i in b}) for b in side_by_side) == 3
    lines = bench_loader(root, Split.TRAIN, 2, (32, 64), 4, 6, 3, 3, 2, cache_dir=tmp_path)
    assert "decisions" in lines[0] and "reference path" in lines[1] and "x" in lines[2] and "peak RSS" in lines[2]
    assert list(tmp_path.glob("frames-train-32x64-*.npy"))
