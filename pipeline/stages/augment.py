"""Augmentation stage (SPEC §3.15): seeded, relabelled variants of every training recording.

Each recording the split assigns to ``train`` gets ``augment.variants`` variants aug-1 ..
aug-n, each drawn from a seed derived from (augment.seed, recording, variant index); no
validation or test recording is touched. A variant's hulls and teleop commands are
transformed (pipeline/core/augment.py) and the ``label_episode`` of pipeline/core/labelling.py re-derives every
label from them, with geometry unavailable. The stage writes ``variants.parquet`` (each
variant's drawn parameters: its pixels re-render exactly from them), ``decisions.parquet``
(episode by episode, in episode order), ``episodes.parquet`` and, with
``augment.write_frames``, ``frames/<episode_id>.npy``: the variant's frames at the stride
decisions, uint8 (n, H, W, 3) in step order. Without it the training loader renders the
same frames on the fly with ``AugmentTransform.image``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pipeline.config import AugmentParams, ExecutorParams, LabelParams
from pipeline.core.augment import (
    AugmentError,
    AugmentTransform,
    augmented_inputs,
    train_recordings,
    variant_id,
    variant_seed,
    write_frames,
)
from pipeline.core.dataset_layout import frames_file
from pipeline.core.executor import map_episodes
from pipeline.core.labelling import episode_id, label_episode, read_episode_inputs
from pipeline.core.raw_layout import VIDEO
from schemas.augment import AugmentVariant
from schemas.records import Decision, Episode, RecordingMetadata
from schemas.tables import read_records, write_table, write_table_by_group


@dataclass(frozen=True)
class _Job:
    metadata: RecordingMetadata
    transform: AugmentTransform
    hulls: Path
    review_dir: Path
    ingest_dir: Path
    video: Path | None  # set when the variant's frames are written
    out_dir: Path
    labels: LabelParams


def _augment_job(job: _Job) -> tuple[AugmentVariant, list[Decision], Episode]:
    """Label one variant and, if asked, render its frames."""
    transform = job.transform
    decisions, episode = label_episode(
        augmented_inputs(
            read_episode_inputs(job.metadata, job.hulls, job.review_dir, job.ingest_dir), transform, job.labels.tau_a
        ),
        job.labels,
        transform.variant,
    )
    frames_path = None
    if job.video is not None:
        frames_path = frames_file(episode.episode_id)  # the same path in the assembled dataset
        steps = [d.frame_index for d in decisions if not d.is_transition]
        write_frames(job.video, transform, steps, job.out_dir / frames_path)
    return transform.record(job.metadata.recording_id, frames_path), decisions, episode


def _collect(
    results: Iterator[tuple[AugmentVariant, list[Decision], Episode]],
    variants: list[AugmentVariant],
    episodes: list[Episode],
) -> Iterator[list[Decision]]:
    for variant, decisions, episode in results:
        variants.append(variant)
        episodes.append(episode)
        yield decisions


@dataclass(frozen=True)
class AugmentSummary:
    recordings: int
    variants: int
    steps: int
    frames: bool

    def __str__(self) -> str:
        frames = ", frames written" if self.frames else ""
        return f"augment: {self.recordings} training recordings, {self.variants} variants, {self.steps} steps{frames}"


def augment(
    assignments: Path,
    hulls: Path,
    review_dir: Path,
    ingest_dir: Path,
    raw: Path,
    out_dir: Path,
    augment: AugmentParams,
    labels: LabelParams,
    executor: ExecutorParams,
) -> AugmentSummary:
    """Draw, label and (optionally) render every training recording's variants into ``out_dir``."""
    train = train_recordings(assignments)
    recordings = {m.recording_id: m for m in read_records(ingest_dir / "recordings.parquet", RecordingMetadata)}
    if missing := [r for r in train if r not in recordings]:
        raise AugmentError(f"{assignments}: training recordings not ingested: {', '.join(missing)}")
    p = augment
    jobs = sorted(
        (
            _Job(
                recordings[r],
                AugmentTransform.draw(
                    variant_id(i), variant_seed(p.seed, r, i), p, recordings[r].width, recordings[r].height
                ),
                hulls,
                review_dir,
                ingest_dir,
                raw / r / VIDEO if p.write_frames else None,
                out_dir,
                labels,
            )
            for r in train
            for i in range(1, p.variants + 1)
        ),
        key=lambda job: episode_id(job.metadata.recording_id, job.transform.variant),
    )
    variants: list[AugmentVariant] = []
    episodes: list[Episode] = []
    out_dir.mkdir(parents=True, exist_ok=True)
    batches = _collect(map_episodes(_augment_job, jobs, executor, desc="augment"), variants, episodes)
    write_table_by_group(batches, Decision, out_dir / "decisions.parquet")
    write_table(variants, AugmentVariant, out_dir / "variants.parquet")
    write_table(episodes, Episode, out_dir / "episodes.parquet")
    return AugmentSummary(len(train), len(variants), sum(e.n_steps for e in episodes), p.write_frames)
