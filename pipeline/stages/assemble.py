"""Assembly stage: the released dataset ``data/endocausal`` from the pipeline's outputs.

Layout (replaced atomically as a whole):

- ``tables/``: every table of ``schemas.dataset.DATASET_TABLES``, validated on the way through:
  decisions (original with their split, augmented as train, one SplitDecision schema),
  episodes, the provenance of every label (recordings, the raw-file manifest, the command
  log ``frames``, proposals, reviewed instances, events, hulls, split assignments, augment
  variants, pointmap_index), frames_index (FrameLocation) and excluded_recordings (the
  ingested recordings the review import left out, with the reason; their rows of the ingest
  and proposal tables are not copied). Tables keyed by recording are copied one recording at
  a time (one row group each).
- ``frames/<recording_id>.npy``: uint8 (n, H, W, 3), the frames any decision of the
  recording (original or augmented) uses, in frame order, decoded from the video in a stream.
- ``pointmaps/<episode_id>.npy``: the point-map files, hardlinked when possible, else copied.
- ``meta/info.json``, ``meta/params.json`` (the dataset sections of the parameters it was built
  with), ``meta/stats.json``, ``plots/*.csv`` and ``README.md``. The stats and the card show whether
  the data asks a policy to steer: over the stride decisions of original episodes and of augmented
  variants, the motion actions, the share of steering actions (per navigation state too) and the
  target's offset from the image centre against tau_a.

With the raw directory, this is all ``endocausal provenance`` and ``endocausal audit`` need.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import shutil
import subprocess
from collections import Counter, defaultdict
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import yaml

from pipeline.config import Params, dataset_params, dataset_params_hash
from pipeline.core.dataset_layout import DatasetLayout, dataset_counts, frame_locations
from pipeline.core.executor import map_episodes
from pipeline.core.raw_layout import VIDEO
from pipeline.core.split import check_leakage
from pipeline.core.steering_stats import bin_range, steering_stats
from pipeline.core.video import iter_video_frames
from pipeline.rules import RULE_VERSION
from pipeline.rules.point_map_pack import MAP_SHAPE, VIEWS
from schemas.arrow import arrow_schema
from schemas.atomic import atomic_path
from schemas.augment import AugmentVariant
from schemas.dataset import DATASET_TABLES, FrameLocation
from schemas.errors import EndoCausalError
from schemas.pointmaps import PointMapIndex
from schemas.records import Decision, Episode, ExcludedRecording, Record, RecordingMetadata
from schemas.split import SplitAssignment, SplitDecision
from schemas.tables import read_records, write_table, write_table_by_group
from schemas.vocab import ORIGINAL, STEERING_ACTIONS, MotionAction, NavigationState, Split


class AssembleError(EndoCausalError, ValueError):
    """The inputs disagree: an augmented recording outside train, or a video shorter than its decisions."""


@dataclass(frozen=True)
class Inputs:
    """The stage outputs the dataset is assembled from."""

    ingest: Path
    raw: Path
    review: Path
    labels: Path
    split: Path
    augment: Path
    pointmaps: Path
    proposals: Path

    def copied_tables(self) -> dict[str, Path]:
        """The dataset tables copied from a stage output, by table name."""
        return {
            "recordings": self.review / "recordings.parquet",  # the ingested ones the review kept
            "manifest": self.ingest / "manifest.parquet",
            "frames": self.ingest / "frames.parquet",
            "proposals": self.proposals / "proposals.parquet",
            "instances": self.review / "instances.parquet",
            "events": self.review / "events.parquet",
            "hulls": self.labels / "hulls.parquet",
            "split_assignments": self.split / "assignments.parquet",
            "augment_variants": self.augment / "variants.parquet",
        }


@dataclass(frozen=True)
class _FramesJob:
    video: Path
    frames: tuple[int, ...]
    width: int
    height: int
    path: Path


def write_recording_frames(job: _FramesJob) -> None:
    """Decode ``job.frames`` (increasing) of one video into a uint8 (n, H, W, 3) .npy, streamed and atomic."""
    with atomic_path(job.path) as tmp:
        out = np.lib.format.open_memmap(
            tmp, mode="w+", dtype=np.uint8, shape=(len(job.frames), job.height, job.width, 3)
        )
        wanted = iter(enumerate(job.frames))
        row, frame = next(wanted, (len(job.frames), -1))
        for index, rgb in enumerate(
            itertools.islice(iter_video_frames(job.video), job.frames[-1] + 1 if job.frames else 0)
        ):
            if index == frame:
                out[row] = rgb
                row, frame = next(wanted, (len(job.frames), -1))
        if row < len(job.frames):
            raise AssembleError(f"{job.video}: the video ends before frame {frame}")
        out.flush()
        del out


def code_version(cwd: Path) -> str:
    """``git rev-parse HEAD`` of ``cwd``, ``+dirty`` when files other than data/ and dvc.lock changed;
    "unknown" without git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True)
        status = subprocess.run(["git", "status", "--porcelain"], cwd=cwd, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    # dvc.lock changes while `dvc repro` runs, before assemble: it records outputs, not code
    dirty = any(
        not line[3:].startswith(("data/", '"data/')) and line[3:] != "dvc.lock" for line in status.stdout.splitlines()
    )
    return head.stdout.strip() + ("+dirty" if dirty else "")


def _link_or_copy(source: Path, target: Path) -> None:
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def _all_decisions(inputs: Inputs, splits: Mapping[str, Split]) -> list[SplitDecision]:
    original = read_records(inputs.split / "decisions.parquet", SplitDecision)
    augmented = read_records(inputs.augment / "decisions.parquet", Decision)
    if outside := sorted({d.recording_id for d in augmented if splits.get(d.recording_id) is not Split.TRAIN}):
        raise AssembleError(f"augmented decisions of recordings not in train: {', '.join(outside)}")
    rows = original + [SplitDecision(**d.model_dump(), split=Split.TRAIN) for d in augmented]
    check_leakage(rows)
    return rows


def _copy_table(
    source: Path, model: type[Record], target: Path, recording_ids: Sequence[str], left_out: Collection[str]
) -> None:
    """Validate and copy one table; one recording at a time when it is keyed by recording, the
    rows of the recordings ``left_out`` dropped."""
    if model.SORT_KEY[:1] != ("recording_id",):
        write_table(read_records(source, model), model, target)
        return
    present = pq.read_table(source, columns=["recording_id"]).column("recording_id")
    if unknown := sorted(set(pc.unique(present).to_pylist()) - set(recording_ids) - set(left_out)):
        raise AssembleError(f"{source}: rows of recordings that were not ingested: {', '.join(unknown)}")
    groups = (read_records(source, model, {"recording_id": r}) for r in sorted(recording_ids))
    write_table_by_group(groups, model, target)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)


def _write_json(path: Path, value: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(value, indent=2, sort_keys=True) + "\n")


def _stats(decisions: Sequence[SplitDecision], episodes: Sequence[Episode], tau_a: float) -> dict[str, Any]:
    actions = Counter((d.split.value, d.motion_action.value) for d in decisions)
    states = Counter((d.split.value, d.navigation_state.value) for d in decisions)
    frames = [e.frame_count for e in episodes]
    steps = [e.n_steps for e in episodes]
    stride = [d for d in decisions if not d.is_transition]
    return {
        "motion_action": {s.value: {a.value: actions[s.value, a.value] for a in MotionAction} for s in Split},
        "navigation_state": {s.value: {n.value: states[s.value, n.value] for n in NavigationState} for s in Split},
        "episode_length": {
            name: {"min": min(v, default=0), "max": max(v, default=0), "mean": round(float(np.mean(v)), 3) if v else 0}
            for name, v in (("frames", frames), ("steps", steps))
        },
        # the decision steps only: the off-stride reconstruction-transition samples are no policy decisions
        "stride_decisions": {
            "steering_actions": [a.value for a in STEERING_ACTIONS],
            "tau_a": tau_a,
            "original": steering_stats([d for d in stride if d.variant == ORIGINAL], tau_a),
            "augmented": steering_stats([d for d in stride if d.variant != ORIGINAL], tau_a),
        },
    }


def _write_plots(plots: Path, stats: Mapping[str, Any], episodes: Sequence[Episode]) -> None:
    plots.mkdir()
    for name, vocab in (("motion_action", MotionAction), ("navigation_state", NavigationState)):
        rows = [[f"{s.value}/{v.value}", stats[name][s.value][v.value]] for s in Split for v in vocab]
        _write_csv(plots / f"{name}.csv", [f"split/{name}", "count"], rows)
    lengths = [[e.episode_id, e.variant, e.frame_count, e.n_steps] for e in episodes]
    _write_csv(plots / "episode_length.csv", ["episode_id", "variant", "frames", "steps"], lengths)
    original = stats["stride_decisions"]["original"]
    actions = [[a, c["count"], c["share"]] for a, c in original["motion_action"].items()]
    _write_csv(plots / "original_motion_action.csv", ["motion_action", "count", "share"], actions)
    by_state = [[n, c["decisions"], c["steering"], c["share"]] for n, c in original["steering_by_state"].items()]
    _write_csv(
        plots / "original_steering_by_state.csv", ["navigation_state", "decisions", "steering", "share"], by_state
    )
    offset = original["target_offset"]
    counts = {axis: {b["px"]: b["count"] for b in offset[axis]} for axis in ("dx", "dy", "chebyshev")}
    rows = [[edge, *(c.get(edge, 0) for c in counts.values())] for edge in bin_range(set().union(*counts.values()))]
    _write_csv(plots / "original_target_offset.csv", ["offset_px", *counts], rows)


def _percent(share: float | None) -> str:
    return "–" if share is None else f"{100 * share:.1f}%"


def _table(first: str, columns: Sequence[Mapping[str, str]]) -> str:
    """A markdown table: the row labels under ``first``, then the original and the augmented column."""
    lines = [f"| {first} | original | augmented |", "|---|---|---|"]
    lines += [f"| {label} | " + " | ".join(column[label] for column in columns) + " |" for label in columns[0]]
    return "\n".join(lines)


def _offset_cells(offset: Mapping[str, Any], tau_a: float) -> dict[str, str]:
    """The card's Chebyshev-offset summary of one group of decisions, by row label."""
    cells = {"decisions with / without a target": f"{offset['with_target']} / {offset['no_target']}"}
    for name, px in offset["chebyshev_px"].items():
        cells[name] = "–" if px is None else f"{px:.1f} px ({px / tau_a:.2f} tau_a)"
    cells["beyond tau_a"] = _percent(offset["beyond_tau_a"]["share"])
    return cells


def _steering_card(stride: Mapping[str, Any]) -> str:
    """The card's section on whether the stride decisions ask a policy to steer."""
    groups = [stride["original"], stride["augmented"]]
    actions = [
        {a: f"{c['count']} ({_percent(c['share'])})" for a, c in g["motion_action"].items()}
        | {"**steering**": _percent(g["steering_share"])}
        for g in groups
    ]
    states = [
        {n: f"{_percent(c['share'])} of {c['decisions']}" for n, c in g["steering_by_state"].items()} for g in groups
    ]
    offsets = [_offset_cells(g["target_offset"], stride["tau_a"]) for g in groups]
    return f"""## Steering

Over the stride decisions (the decision steps, not the reconstruction-transition samples):
{groups[0]["decisions"]} of original episodes, {groups[1]["decisions"]} of augmented variants. Steering actions:
the eight in-plane actions ({", ".join(stride["steering_actions"])}).

{_table("motion action", actions)}

Share of the decisions with a steering action, per navigation state:

{_table("navigation state", states)}

Target offset: the target centroid minus the image centre, its Chebyshev norm max(|dx|, |dy|), over the
decisions with a target (tau_a = {stride["tau_a"]:g} px; the histograms are in `meta/stats.json` and `plots/`):

{_table("Chebyshev offset", offsets)}
"""


_SIZE_CATEGORIES = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (float("inf"), "n>100K"))


def _front_matter(info: Mapping[str, Any], license_id: str) -> str:
    """The card's YAML metadata in the Hugging Face dataset-card convention: one config per table."""
    decisions = sum(info["counts"]["decisions"].values())
    size = next(name for bound, name in _SIZE_CATEGORIES if decisions < bound)
    meta = {
        "license": license_id,
        "pretty_name": f"EndoCausal {info['version']}",
        "task_categories": ["robotics"],
        "tags": ["endoscopy", "medical", "vision-language-action", "navigation", "point-maps", "simulation"],
        "size_categories": [size],
        "configs": [
            {"config_name": "decisions", "data_files": "tables/decisions.parquet", "default": True},
            {"config_name": "episodes", "data_files": "tables/episodes.parquet"},
            {"config_name": "events", "data_files": "tables/events.parquet"},
        ],
    }
    return "---\n" + yaml.safe_dump(meta, sort_keys=False) + "---\n\n"


def _left_out_card(excluded: Sequence[ExcludedRecording]) -> str:
    """The card's section on the ingested recordings that are not in the dataset, and why."""
    if not excluded:
        return "None: every ingested recording is in the dataset.\n"
    lines = [f"- `{e.recording_id}`: " + (f"`{e.file}`: " if e.file else "") + e.reason for e in excluded]
    return (
        f"{len(excluded)} ingested recording(s) have no review the (lenient) review import could read and are not "
        "in the dataset; `tables/excluded_recordings.parquet` and the review import's report say the same:\n\n"
        + "\n".join(lines)
        + "\n"
    )


def _card(
    info: Mapping[str, Any], stats: Mapping[str, Any], license_id: str, excluded: Sequence[ExcludedRecording]
) -> str:
    counts = info["counts"]
    rows = "\n".join(f"| {s} | {len(info['splits'][s])} | {counts['decisions'][s]} |" for s in (x.value for x in Split))
    fields = "\n".join(f"- `{name}`: {kind}" for name, kind in info["features"]["decisions"].items())
    return (
        _front_matter(info, license_id)
        + f"""# EndoCausal {info["version"]}

Robotic-endoscopy decision dataset: per decision step, the endoscope frame, the navigation
state, safety constraint, motion and reconstruction actions, lesion labels, a causal
reasoning string and per-episode report targets; point maps [X, Y, Z, M] (112 x 112) of the
reconstruction-active frames. Augmented variants (train only) are stored as their drawn
transform parameters and rendered on load.

| split | recordings | decisions |
|---|---|---|
{rows}

Episodes: {counts["episodes"]["original"]} original, {counts["episodes"]["augmented"]} augmented;
frames stored: {counts["frames"]}; point-map views: {counts["pointmap_views"]}.

## Recordings left out

{_left_out_card(excluded)}
## Fields of `tables/decisions.parquet`

{fields}

Images: uint8 {info["features"]["image"]["shapes"]} in `frames/<recording_id>.npy`, located by
`tables/frames_index.parquet`. Point maps: float16 (n, {", ".join(map(str, MAP_SHAPE))}) in
`pointmaps/<episode_id>.npy`, located by `tables/pointmap_index.parquet`.

{_steering_card(stats["stride_decisions"])}
## Provenance

Code version `{info["code_version"]}`, label rules `{info["rule_version"]}` (every decision row
carries it), parameters hash `{info["params_hash"]}` (the dataset's sections of params.yaml,
stored as `meta/params.json`), built by the DVC stage `assemble` (dvc.yaml / dvc.lock).
Every label traces back through the tables: `recordings` and `manifest` (sha256 of each raw
file), the command log `frames`, `proposals` (backend, model, checkpoint hash, prompt, score),
the reviewed `instances` (tool, reviewer, time, status, IoU to the proposal), `hulls`,
`events`, `split_assignments`, `augment_variants` (every augmentation parameter) and
`pointmap_index` (estimator, model and checkpoint); `excluded_recordings` names the ingested
recordings left out. `endocausal provenance EPISODE STEP` prints the chain of one sample;
`endocausal audit` re-verifies the whole dataset, every raw recording in it or left out.

## Loading

```python
from training.dataset import EndoCausalDataset

train = EndoCausalDataset("data/endocausal", "train", history=4)
sample = train[0]  # image, history, instruction, clip, targets
```
"""
    )


def assemble(inputs: Inputs, out_dir: Path, params: Params, project: Path = Path(".")) -> dict[str, Any]:
    """Build the dataset into ``out_dir`` (replaced atomically) and return its info.json."""
    recordings = read_records(inputs.review / "recordings.parquet", RecordingMetadata)
    excluded = read_records(inputs.review / "excluded.parquet", ExcludedRecording)
    splits = {a.recording_id: a.split for a in read_records(inputs.split / "assignments.parquet", SplitAssignment)}
    decisions = _all_decisions(inputs, splits)
    episodes = read_records(inputs.labels / "episodes.parquet", Episode)
    episodes += read_records(inputs.augment / "episodes.parquet", Episode)
    views = read_records(inputs.pointmaps / "index.parquet", PointMapIndex)

    used: dict[str, set[int]] = defaultdict(set)
    for d in decisions:
        used[d.recording_id].add(d.frame_index)
    frames = {m.recording_id: tuple(sorted(used[m.recording_id])) for m in recordings}
    locations = frame_locations(frames)

    with atomic_path(out_dir) as tmp:
        out = DatasetLayout(tmp)
        for directory in (out.tables_dir, out.frames_dir, out.pointmaps_dir, out.meta_dir):
            directory.mkdir(parents=True)
        write_table(decisions, SplitDecision, out.table("decisions"))
        write_table(episodes, Episode, out.table("episodes"))
        recording_ids, left_out = [m.recording_id for m in recordings], [e.recording_id for e in excluded]
        for name, source in inputs.copied_tables().items():
            _copy_table(source, DATASET_TABLES[name], out.table(name), recording_ids, left_out)
        write_table(excluded, ExcludedRecording, out.table("excluded_recordings"))
        write_table(views, PointMapIndex, out.table("pointmap_index"))
        write_table(locations, FrameLocation, out.table("frames_index"))

        jobs = [
            _FramesJob(
                inputs.raw / m.recording_id / VIDEO,
                frames[m.recording_id],
                m.width,
                m.height,
                out.frames(m.recording_id),
            )
            for m in recordings
        ]
        for _ in map_episodes(write_recording_frames, jobs, params.executor, "assemble frames"):
            pass
        for source in sorted(inputs.pointmaps.glob("*.npy")):
            _link_or_copy(source, out.pointmaps_dir / source.name)
        for variant in read_records(inputs.augment / "variants.parquet", AugmentVariant):
            if variant.frames_path:  # augment.write_frames: frames/<episode_id>.npy, the same path in the dataset
                _link_or_copy(inputs.augment / variant.frames_path, out.path(variant.frames_path))

        split_ids = {s.value: sorted(r for r, x in splits.items() if x is s) for s in Split}
        info = {
            "name": "EndoCausal",
            "version": params.assemble.version,
            "instruction": params.assemble.instruction,
            "counts": dataset_counts(
                len(recordings), [e.variant for e in episodes], [d.split for d in decisions], len(locations), len(views)
            ),
            "features": {
                "decisions": {f.name: str(f.type) for f in arrow_schema(SplitDecision)},
                "image": {"dtype": "uint8", "shapes": sorted({(m.height, m.width, 3) for m in recordings})},
                "pointmap": {"dtype": "float16", "shape": list(MAP_SHAPE), "clip_shape": [4, VIEWS, *MAP_SHAPE[1:]]},
            },
            "splits": split_ids,
            "params_hash": dataset_params_hash(params),
            "code_version": code_version(project),
            "rule_version": RULE_VERSION,
        }
        info = json.loads(json.dumps(info))
        stats = _stats(decisions, episodes, params.labels.tau_a)
        _write_json(out.info, info)
        _write_json(out.params, dataset_params(params))
        _write_json(out.stats, stats)
        _write_plots(out.plots_dir, stats, sorted(episodes, key=lambda e: e.episode_id))
        out.card.write_text(_card(info, stats, params.assemble.license, excluded))
    return info
