"""``endocausal sample``: simulated phantom recordings in the raw layout of the lab.

Per recording::

    RAW/<id>/video.mp4         20 fps video
    RAW/<id>/commands.csv      per-frame teleoperation command (action and motor vector)
    RAW/<id>/metadata.json     RecordingMetadata
    ANNOTATIONS/<id>.xml       reviewed annotations, CVAT for video 1.1
    GROUNDTRUTH/<id>/depth.npz      z-depth, uint16 in 1/100 mm (0: far lumen)
    GROUNDTRUTH/<id>/instances.npz  per-frame instance ids and the id table
    GROUNDTRUTH/<id>/frames.parquet tip pose, clearances and contacts per frame

Ground truth is kept apart from the raw data: it exists only for validation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from annotator.cvat import write_cvat_video
from pipeline.config import Params
from pipeline.core.executor import map_episodes
from pipeline.core.raw_layout import COMMANDS, METADATA, VIDEO, write_command_log
from pipeline.core.video import write_video
from pipeline.phantom.annotate import reviewed_task
from pipeline.phantom.episode import RecordingSpec, SimulatedEpisode, simulate_episode
from pipeline.phantom.recordings import recording_specs
from pipeline.phantom.render import instance_table
from schemas.atomic import atomic_path
from schemas.records import Intrinsics, RecordingMetadata, RecordingSource

DEVICE = "phantom-simulator"


def _write_recording(episode: SimulatedEpisode, params: Params, raw: Path, annotations: Path, truth: Path) -> None:
    spec, camera = episode.spec, episode.camera
    rec_dir = raw / spec.recording_id
    rec_dir.mkdir(parents=True)
    fps = params.sample.fps
    write_video(episode.rgb, fps, rec_dir / VIDEO)
    write_command_log(episode.actions, fps, rec_dir / COMMANDS)
    meta = RecordingMetadata(
        recording_id=spec.recording_id,
        organ=spec.organ,
        fps=fps,
        width=camera.width,
        height=camera.height,
        frame_count=len(episode.actions),
        intrinsics=Intrinsics(fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy),
        source=RecordingSource.SIMULATED,
        device=DEVICE,
        generator=f"endocausal phantom simulator, seed {spec.seed}, attempt {episode.attempt}",
    )
    (rec_dir / METADATA).write_text(meta.model_dump_json(indent=2) + "\n")

    write_cvat_video(reviewed_task(episode, VIDEO), annotations / f"{spec.recording_id}.xml")

    gt = truth / spec.recording_id
    gt.mkdir(parents=True)
    depth = np.clip(np.rint(episode.depth * 100), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    np.savez_compressed(gt / "depth.npz", depth_mm_x100=depth)
    table = json.dumps(
        [
            {"instance_id": i.instance_id, "class": i.instance_class.value, "index": i.index}
            for i in instance_table(episode.anatomy)
        ]
    )
    np.savez_compressed(gt / "instances.npz", instances=episode.instances, table=np.array(table))
    pd.DataFrame(episode.truth).to_parquet(gt / "frames.parquet", index=False, compression="zstd")


def _simulate_and_write(job: tuple[RecordingSpec, Params, Path, Path, Path]) -> tuple[str, int]:
    spec, params, raw, annotations, truth = job
    episode = simulate_episode(spec, params)
    _write_recording(episode, params, raw, annotations, truth)
    return spec.recording_id, len(episode.actions)


def write_sample(
    params: Params, raw: Path, annotations: Path, truth: Path, specs: list[RecordingSpec] | None = None
) -> list[tuple[str, int]]:
    """Simulate every recording of the sample (or ``specs``), in parallel; all outputs appear at once."""
    specs = recording_specs(params) if specs is None else specs
    with atomic_path(raw) as raw_tmp, atomic_path(annotations) as ann_tmp, atomic_path(truth) as gt_tmp:
        for path in (raw_tmp, ann_tmp, gt_tmp):
            path.mkdir(parents=True)
        jobs = [(spec, params, raw_tmp, ann_tmp, gt_tmp) for spec in specs]
        written = list(map_episodes(_simulate_and_write, jobs, params.executor, desc="sample"))
    frames = sum(n for _, n in written)
    print(f"sample: {len(written)} recordings, {frames} frames -> {raw}, {annotations}, {truth}")
    return written
