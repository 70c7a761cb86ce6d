"""The full-scale benchmark's generated set is real pipeline input (tiny here)."""

from __future__ import annotations

from pipeline.config import load_params
from pipeline.tools.bench_labels import bench_labels, generate
from schemas.records import Decision, Event, FrameRecord, InstanceAnnotation, RecordingMetadata
from schemas.tables import read_records


def test_generated_set_validates_and_labels(tmp_path):
    data = generate(tmp_path, episodes=3, frames=200, width=320, height=256, seed=1)
    assert len(read_records(data.ingest / "recordings.parquet", RecordingMetadata)) == 3
    assert len(read_records(data.ingest / "frames.parquet", FrameRecord)) == 600
    instances = read_records(data.review / "instances.parquet", InstanceAnnotation)
    assert len(instances) == data.instances and {len(a.polygon) for a in instances} == {24}
    assert len(read_records(data.review / "events.parquet", Event)) == 3 * 7
    lines = bench_labels(load_params("params.yaml"), tmp_path / "run", episodes=3, frames=200)
    assert [line.split(":")[0] for line in lines[1:3]] == ["hulls", "labels"] and "frames/s" in lines[1]
    decisions = read_records(tmp_path / "run" / "labels" / "decisions.parquet", Decision)
    assert {d.episode_id for d in decisions} == {f"bench-{i:04d}-original" for i in range(3)}
