"""Export-review stage: proposals out as review tasks for the annotators' tools.

cvat/<id>.xml              CVAT for video 1.1: a polygon track per proposed track (or
                           CVAT RLE masks, review_export.cvat_masks), proposed event tags
coco/<id>.json             COCO instances with RLE segmentations and proposal ids
labelstudio/tasks.json     Label Studio tasks with predictions, every
                           review_export.labelstudio_stride-th frame that has proposals
labelstudio/label_config.xml, labelstudio/frames/<id>/<frame>.png
                           the project's labeling config and the task images (serve the
                           folder as Label Studio local files)
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import cv2

from annotator.coco import coco_review_task, write_coco
from annotator.cvat import CvatTag, proposal_review_task, write_cvat_video
from annotator.labelstudio import LABEL_CONFIG, labelstudio_tasks
from pipeline.config import ReviewExportParams
from pipeline.core.raw_layout import VIDEO
from pipeline.core.video import iter_video_frames
from schemas.atomic import atomic_path
from schemas.records import FrameRecord, Proposal, RecordingMetadata
from schemas.tables import read_records
from schemas.vocab import EventType, InstanceClass, MotionAction, Termination

CONFIRMATION_RUN = 10  # consecutive frames with a stenosis proposal that suggest its confirmation


def proposed_events(proposals: list[Proposal], commands: list[FrameRecord]) -> tuple[CvatTag, ...]:
    """Event tags suggested to the annotator: the usable view at the first proposed lumen,
    stenosis confirmation at the first run of CONFIRMATION_RUN frames with a proposed
    stenosis, termination at the final run of ``stop`` commands."""
    tags = []
    lumen = sorted({p.frame_index for p in proposals if p.instance_class is InstanceClass.LUMEN})
    if lumen:
        tags.append(CvatTag(lumen[0], EventType.USABLE_VIEW.value))
    stenosis = {p.frame_index for p in proposals if p.instance_class is InstanceClass.STENOSIS}
    for frame in sorted(stenosis):
        if all(frame + k in stenosis for k in range(CONFIRMATION_RUN)):
            tags.append(CvatTag(frame, EventType.STENOSIS_CONFIRMATION.value))
            break
    stops = [c.frame_index for c in commands]
    last = len(commands)
    while last > 0 and commands[last - 1].action is MotionAction.STOP:
        last -= 1
    if last < len(stops):
        tags.append(CvatTag(stops[last], EventType.TERMINATION.value, {"outcome": Termination.COMPLETE.value}))
    return tuple(sorted(tags, key=lambda t: (t.frame, t.label)))


def labelstudio_image_url(recording_id: str, frame_index: int) -> str:
    return f"/data/local-files/?d=frames/{recording_id}/{frame_index:06d}.png"


def export_review(
    proposals_table: Path, ingest_dir: Path, raw_root: Path, out: Path, review_export: ReviewExportParams
) -> int:
    """Write the review tasks of every recording; returns the number of recordings."""
    recordings = read_records(ingest_dir / "recordings.parquet", RecordingMetadata)
    proposals = read_records(proposals_table, Proposal)
    by_recording: dict[str, list[Proposal]] = defaultdict(list)
    for p in proposals:
        by_recording[p.recording_id].append(p)
    commands: dict[str, list[FrameRecord]] = defaultdict(list)
    for frame in read_records(ingest_dir / "frames.parquet", FrameRecord):
        commands[frame.recording_id].append(frame)
    tasks = labelstudio_tasks(
        proposals,
        {m.recording_id: m for m in recordings},
        labelstudio_image_url,
        stride=review_export.labelstudio_stride,
    )
    wanted = {(t["data"]["recording_id"], t["data"]["frame_index"]) for t in tasks}
    with atomic_path(out) as tmp:
        for sub in ("cvat", "coco", "labelstudio"):
            (tmp / sub).mkdir(parents=True)
        for meta in recordings:
            props = by_recording.get(meta.recording_id, [])
            tags = proposed_events(props, commands[meta.recording_id])
            task = proposal_review_task(props, meta, tags, as_masks=review_export.cvat_masks)
            write_cvat_video(task, tmp / "cvat" / f"{meta.recording_id}.xml")
            write_coco(coco_review_task(props, meta), tmp / "coco" / f"{meta.recording_id}.json")
            _write_frames(
                raw_root / meta.recording_id / VIDEO,
                meta.recording_id,
                wanted,
                tmp / "labelstudio" / "frames" / meta.recording_id,
            )
        (tmp / "labelstudio" / "tasks.json").write_text(json.dumps(tasks, indent=1, sort_keys=True) + "\n")
        (tmp / "labelstudio" / "label_config.xml").write_text(LABEL_CONFIG)
    return len(recordings)


def _write_frames(video: Path, recording_id: str, wanted: set[tuple[str, int]], folder: Path) -> None:
    """PNG images of the frames Label Studio tasks show, decoding the video once."""
    folder.mkdir(parents=True)
    last = max((f for r, f in wanted if r == recording_id), default=-1)
    for index, frame in enumerate(iter_video_frames(video)):
        if index > last:
            break
        if (recording_id, index) in wanted:
            cv2.imwrite(str(folder / f"{index:06d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
