"""A full-scale annotation set for benchmarking hulls and labels (SPEC §2 scale).

Writes, per episode, what review import and ingest would: a valid event timeline, the
per-frame command log, and reviewed polygons of three classes (stenosis, polyp, ulcer)
that drift and breathe across frames (noisy 24-gons), at ~1 instance per frame. Tables
are built with Arrow directly, one episode at a time: generating is not what is measured.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.config import Params
from pipeline.rules.timeline import ORDER
from schemas.arrow import arrow_schema
from schemas.records import Event, FrameRecord, InstanceAnnotation, Intrinsics, RecordingMetadata, RecordingSource
from schemas.tables import write_table
from schemas.vocab import EventType, InstanceClass, MotionAction, OpeningShape, Organ, Termination

VERTICES = 24
CLASS_SHARE = {InstanceClass.STENOSIS: 0.6, InstanceClass.POLYP: 0.25, InstanceClass.ULCER: 0.15}


@dataclass(frozen=True)
class BenchSet:
    ingest: Path
    review: Path
    episodes: int
    frames: int
    instances: int


def _polygons(rng: np.random.Generator, n: int, width: int, height: int) -> np.ndarray:
    """(n, VERTICES, 2) noisy ellipses on a smooth random path."""
    t = np.arange(n)[:, None]
    cx = width / 2 + width / 4 * np.sin(t / 97 + rng.uniform(0, 6))
    cy = height / 2 + height / 4 * np.cos(t / 131 + rng.uniform(0, 6))
    r = (18 + 10 * np.sin(t / 53))[:, :, None] * (1 + 0.08 * rng.standard_normal((n, VERTICES, 1)))
    a = np.linspace(0, 2 * np.pi, VERTICES, endpoint=False)[None, :]
    pts = np.stack([cx + r[..., 0] * 1.3 * np.cos(a), cy + r[..., 0] * np.sin(a)], -1)
    return np.clip(pts, 0, [width, height])


def _instances_table(recording: str, frames: int, width: int, height: int, rng: np.random.Generator) -> pa.Table:
    columns: dict[str, list] = {k: [] for k in ("frame", "cls", "track", "poly")}
    for track, (cls, share) in enumerate(CLASS_SHARE.items()):
        start = int(rng.integers(0, int(frames * (1 - share))))
        span = np.arange(start, start + int(frames * share))
        columns["frame"].append(span)
        columns["cls"] += [cls.value] * len(span)
        columns["track"].append(np.full(len(span), track))
        columns["poly"].append(_polygons(rng, len(span), width, height))
    frame = np.concatenate(columns["frame"])
    order = np.lexsort((np.concatenate(columns["track"]), frame))
    poly = np.concatenate(columns["poly"])[order]
    cls = np.asarray(columns["cls"])[order]
    track = np.concatenate(columns["track"])[order]
    frame = frame[order]
    n = len(frame)
    points = pa.FixedSizeListArray.from_arrays(pa.array(poly.reshape(-1), pa.float64()), 2)
    polygon = pa.ListArray.from_arrays(
        pa.array(np.arange(0, n * VERTICES + 1, VERTICES, dtype=np.int32)), points.cast(pa.list_(pa.float64()))
    )
    ids = [f"{recording}/f{f}/{c}/t{t}" for f, c, t in zip(frame.tolist(), cls.tolist(), track.tolist())]
    schema = arrow_schema(InstanceAnnotation)
    data = {
        "annotation_id": ids,
        "recording_id": [recording] * n,
        "frame_index": frame,
        "instance_class": cls,
        "track_id": track,
        "polygon": polygon,
        "opening_shape": [OpeningShape.IRREGULAR.value if c == "stenosis" else None for c in cls.tolist()],
        "source": ["bench"] * n,
        "reviewer": ["bench"] * n,
        "review_time": pa.nulls(n, pa.timestamp("us", "UTC")),
        "review_status": ["added"] * n,
        "proposal_id": pa.nulls(n, pa.string()),
        "iou_to_proposal": pa.nulls(n, pa.float64()),
        "needs_review": np.zeros(n, bool),
    }
    return pa.table(
        {
            f.name: pa.array(data[f.name], f.type)
            if not isinstance(data[f.name], pa.Array)
            else data[f.name].cast(f.type)
            for f in schema
        },
        schema=schema,
    )


def _events(recording: str, frames: int) -> list[Event]:
    marks = np.linspace(0, frames - 20, 7).astype(int) + 10
    return [
        Event(
            event_id=f"{recording}/{k.value}",
            recording_id=recording,
            event_type=k,
            frame_index=int(f),
            termination=Termination.COMPLETE if k is EventType.TERMINATION else None,
            source="bench",
        )
        for k, f in zip(ORDER, marks)
    ]


def generate(out: Path, episodes: int, frames: int, width: int, height: int, seed: int) -> BenchSet:
    """Write the benchmark's ingest and review tables under ``out``."""
    ingest, review = out / "ingest", out / "review"
    ingest.mkdir(parents=True, exist_ok=True)
    review.mkdir(parents=True, exist_ok=True)
    ids = [f"bench-{i:04d}" for i in range(episodes)]
    recordings = [
        RecordingMetadata(
            recording_id=r,
            organ=(Organ.ESOPHAGUS, Organ.COLON)[i % 2],
            fps=20,
            width=width,
            height=height,
            frame_count=frames,
            intrinsics=Intrinsics(fx=100, fy=100, cx=0, cy=0),
            source=RecordingSource.SIMULATED,
            device="bench",
        )
        for i, r in enumerate(ids)
    ]
    for directory in (ingest, review):  # the review import keeps every recording
        write_table(recordings, RecordingMetadata, directory / "recordings.parquet")
    write_table([e for r in ids for e in _events(r, frames)], Event, review / "events.parquet")
    frame_schema, inst_schema = arrow_schema(FrameRecord), arrow_schema(InstanceAnnotation)
    instances = 0
    with (
        pq.ParquetWriter(ingest / "frames.parquet", frame_schema, compression="zstd") as fw,
        pq.ParquetWriter(review / "instances.parquet", inst_schema, compression="zstd") as iw,
    ):
        for i, recording in enumerate(ids):
            f = np.arange(frames)
            fw.write_table(
                pa.table(
                    {
                        "recording_id": [recording] * frames,
                        "frame_index": f,
                        "timestamp_s": f / 20.0,
                        "action": [MotionAction.FORWARD.value] * frames,
                        "motor_yaw": np.zeros(frames, int),
                        "motor_pitch": np.zeros(frames, int),
                        "motor_axial_a": np.ones(frames, int),
                        "motor_axial_b": -np.ones(frames, int),
                    },
                    schema=frame_schema,
                ),
                row_group_size=65_536,
            )
            table = _instances_table(recording, frames, width, height, np.random.default_rng([seed, i]))
            instances += table.num_rows
            iw.write_table(table, row_group_size=65_536)
    return BenchSet(ingest, review, episodes, frames, instances)


def bench_labels(params: Params, out: Path, episodes: int, frames: int) -> list[str]:
    """Generate the set, then time the hulls and labels stages on it; report lines."""
    from pipeline.stages.hulls import hulls
    from pipeline.stages.labels import label

    start = time.perf_counter()
    data = generate(out, episodes, frames, params.sample.width, params.sample.height, params.seed)
    lines = [
        f"generated {data.episodes} episodes x {data.frames} frames, {data.instances} instances "
        f"in {time.perf_counter() - start:.0f} s"
    ]
    total = data.episodes * data.frames
    for name, run in (
        ("hulls", lambda: hulls(data.review / "instances.parquet", out / "labels" / "hulls.parquet", params.executor)),
        (
            "labels",
            lambda: label(
                out / "labels" / "hulls.parquet",
                data.review,
                data.ingest,
                out / "labels",
                params.labels,
                params.executor,
            ),
        ),
    ):
        start = time.perf_counter()
        run()
        seconds = time.perf_counter() - start
        lines.append(f"{name}: {seconds:.1f} s, {total / seconds:,.0f} frames/s")
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    lines.append(
        f"peak memory: driver {own:.0f} MiB, largest worker {workers:.0f} MiB "
        f"({params.executor.workers} workers, backend {params.executor.backend})"
    )
    return lines
