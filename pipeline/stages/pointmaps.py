"""``endocausal pointmaps``: point maps of the reconstruction-active frames (SPEC §3.16).

For every original episode (augmented variants have no point maps, SPEC §3.15) the views
are the frames its decisions' geometry uses (``geometry_frames``, by the geometry rule of
``labels.geometry``: :mod:`pipeline.core.pointmap_views`); an episode that never has geometry
has none. Each
recording's video is decoded once, streaming; the estimator named by ``pointmaps.backend``
gives the maps (:func:`pipeline.pointmaps.view_point_maps`). Output, replacing ``out_dir`` in
one rename::

    OUT/<episode_id>.npy   float16 (n, 4, 112, 112): the episode's views in frame order
    OUT/index.parquet      PointMapIndex: one row per view, with the estimator's provenance

One file per episode keeps DVC fast (few, large files).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from pipeline.config import ExecutorParams, PointMapParams, params_hash
from pipeline.core.executor import map_episodes
from pipeline.core.pointmap_views import EpisodeViews, active_views
from pipeline.core.raw_layout import VIDEO
from pipeline.core.video import iter_video_frames
from pipeline.pointmaps import MAP_SIZE, DepthEstimator, PointMap, load_estimator, view_point_maps
from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError
from schemas.pointmaps import PointMapIndex
from schemas.records import Intrinsics, RecordingMetadata
from schemas.tables import read_records, write_table

INDEX = "index.parquet"


class PointMapInputError(EndoCausalError, ValueError):
    """The decisions name a recording that was not ingested, or a video is shorter than its decisions."""


def pointmaps(
    decisions_table: Path,
    ingest_dir: Path,
    raw_root: Path,
    out_dir: Path,
    pointmaps: PointMapParams,
    executor: ExecutorParams,
) -> int:
    """Write every original episode's point maps and the index; returns the number of views."""
    recordings = {m.recording_id: m for m in read_records(Path(ingest_dir) / "recordings.parquet", RecordingMetadata)}
    episodes = active_views(Path(decisions_table))
    missing = sorted({e.recording_id for e in episodes} - set(recordings))
    if missing:
        raise PointMapInputError(f"{decisions_table}: recordings not in {ingest_dir}: {', '.join(missing)}")
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        jobs = [(e, recordings[e.recording_id], Path(raw_root) / e.recording_id / VIDEO) for e in episodes]
        run = functools.partial(_episode_job, params=pointmaps, out_dir=tmp)
        rows = [row for done in map_episodes(run, jobs, executor, desc="pointmaps") for row in done]
        write_table(rows, PointMapIndex, tmp / INDEX)
    return len(rows)


def _episode_job(
    job: tuple[EpisodeViews, RecordingMetadata, Path], params: PointMapParams, out_dir: Path
) -> list[PointMapIndex]:
    """Estimate one episode's views and write its file; returns its index rows."""
    episode, metadata, video = job
    estimator = load_estimator(params)
    provenance = {
        "estimator": estimator.name,
        "model_id": estimator.model_id,
        "checkpoint_sha256": estimator.checkpoint_sha256,
        "coordinate_frame": estimator.coordinate_frame,
        "params_hash": params_hash(params),
    }
    maps = np.zeros((len(episode.frames), 4, MAP_SIZE, MAP_SIZE), np.float16)
    rows = []
    views = episode_point_maps(estimator, video, episode.frames, metadata.intrinsics)
    for i, (frame, result) in enumerate(zip(episode.frames, views, strict=True)):
        maps[i] = result.values
        rows.append(
            PointMapIndex(
                episode_id=episode.episode_id,
                recording_id=episode.recording_id,
                frame_index=frame,
                file=f"{episode.episode_id}.npy",
                index_in_file=i,
                scale=result.scale,
                valid_fraction=result.valid_fraction,
                **provenance,
            )
        )
    with atomic_path(out_dir / f"{episode.episode_id}.npy") as tmp, open(tmp, "wb") as handle:
        np.save(handle, maps)
    return rows


def episode_point_maps(
    estimator: DepthEstimator, video: Path, frames: Sequence[int], intrinsics: Intrinsics
) -> Iterator[PointMap]:
    """The point map of each of ``frames`` (increasing), decoding the video once.

    Frames go to the estimator in batches of ``estimator.batch_frames``; decoding stops
    after the last frame asked for.
    """
    wanted = iter(frames)
    target = next(wanted, None)
    batch: list[np.ndarray] = []
    if target is None:
        return
    for index, frame in enumerate(iter_video_frames(video)):
        if index != target:
            continue
        batch.append(frame)
        target = next(wanted, None)
        if len(batch) == estimator.batch_frames or target is None:
            yield from view_point_maps(estimator, batch, intrinsics)
            batch = []
        if target is None:
            return
    raise PointMapInputError(f"{video}: the video ends before frame {target}")
