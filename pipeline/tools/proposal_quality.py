"""How good the machine proposals are (SPEC §3.2), on the simulator and on real frames.

Simulator figure: for every recording of a proposals table, every ground-truth instance
on every frame (at least ``min_area`` pixels) is matched to the proposal of its class on
that frame with the highest mask IoU; a missed instance scores 0. A proposal is a false
positive when its best IoU with the instances of its class on its frame is below
``fp_iou``. Figures are per backend and class.

Real-data figure: the classical polyp detector on the Kvasir-SEG and CVC-ClinicDB frames
of ``shared/realdata`` (MANIFEST.csv). Their masks are binary (all polyps in one mask),
so each frame scores the IoU of the union of its polyp proposals with the mask.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from annotator.masks import CocoRle, decode_coco_rle, mask_iou
from pipeline.config import ClassicalParams
from pipeline.proposers.classical import ClassicalProposer
from schemas.records import Proposal
from schemas.vocab import InstanceClass, ProposerBackend

REAL_DATASETS = ("kvasir-seg", "cvc-clinicdb")
MASK_THRESHOLD = 128  # the real masks are JPEG/TIFF grey levels; SOURCES.md says threshold at 128

ClassMask = tuple[InstanceClass, np.ndarray]


@dataclass
class ClassTally:
    """Running totals of one class: matched ground-truth instances and proposals."""

    instances: int = 0
    iou_sum: float = 0.0
    proposals: int = 0
    false_positives: int = 0

    @property
    def mean_iou(self) -> float:
        return self.iou_sum / self.instances if self.instances else float("nan")

    @property
    def fp_rate(self) -> float:
        return self.false_positives / self.proposals if self.proposals else float("nan")

    def add(self, other: ClassTally) -> None:
        self.instances += other.instances
        self.iou_sum += other.iou_sum
        self.proposals += other.proposals
        self.false_positives += other.false_positives


Tallies = dict[InstanceClass, ClassTally]


def score_frame(truth: Sequence[ClassMask], proposals: Sequence[ClassMask], fp_iou: float) -> Tallies:
    """Per-class tallies of one frame (matching rule in the module doc)."""
    tallies: Tallies = defaultdict(ClassTally)
    for cls, mask in truth:
        tally = tallies[cls]
        tally.instances += 1
        tally.iou_sum += max((mask_iou(mask, p) for c, p in proposals if c is cls), default=0.0)
    for cls, mask in proposals:
        tally = tallies[cls]
        tally.proposals += 1
        tally.false_positives += max((mask_iou(mask, t) for c, t in truth if c is cls), default=0.0) < fp_iou
    return dict(tallies)


def truth_instances(ids: np.ndarray, classes: dict[int, InstanceClass], min_area: int) -> list[ClassMask]:
    """The ground-truth instances of one frame's instance-id map."""
    out = []
    for instance_id in np.unique(ids):
        if int(instance_id) in classes:
            mask = ids == instance_id
            if np.count_nonzero(mask) >= min_area:
                out.append((classes[int(instance_id)], mask))
    return out


def read_groundtruth(directory: Path) -> tuple[np.ndarray, dict[int, InstanceClass]]:
    """A recording's (T, H, W) instance ids and its id -> class table (instances.npz)."""
    with np.load(directory / "instances.npz") as data:
        table = json.loads(str(data["table"]))
        return data["instances"], {row["instance_id"]: InstanceClass(row["class"]) for row in table}


def _proposal_mask(p: Proposal) -> np.ndarray:
    return decode_coco_rle(CocoRle(p.mask_rle, p.mask_height, p.mask_width))


def simulator_quality(
    proposals: Iterable[Proposal], groundtruth: Path, min_area: int, fp_iou: float
) -> dict[ProposerBackend, Tallies]:
    """Per backend and class tallies over the recordings the proposals cover."""
    by_recording: dict[str, dict[ProposerBackend, dict[int, list[Proposal]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for p in proposals:
        by_recording[p.recording_id][p.backend][p.frame_index].append(p)
    totals: dict[ProposerBackend, Tallies] = defaultdict(lambda: defaultdict(ClassTally))
    for recording_id in sorted(by_recording):
        ids, classes = read_groundtruth(groundtruth / recording_id)
        for backend, frames in by_recording[recording_id].items():
            for index in range(len(ids)):
                truth = truth_instances(ids[index], classes, min_area)
                found = [(p.instance_class, _proposal_mask(p)) for p in frames.get(index, [])]
                for cls, tally in score_frame(truth, found, fp_iou).items():
                    totals[backend][cls].add(tally)
    return {backend: dict(tallies) for backend, tallies in totals.items()}


@dataclass(frozen=True)
class RealPair:
    """One real frame and its binary polyp mask."""

    dataset: str
    image: Path
    mask: Path


def _decodable(path: Path) -> Path:
    """The PNG copy of a CVC-ClinicDB TIFF (the frames are tagged grey but hold RGB, which
    OpenCV misreads); SOURCES.md documents ``png/`` as pixel-identical."""
    if path.suffix.lower() not in (".tif", ".tiff"):
        return path
    return path.parent.parent / "png" / path.parent.name / f"{path.stem}.png"


def real_pairs(realdata: Path, datasets: Sequence[str] = REAL_DATASETS) -> list[RealPair]:
    """The image/mask pairs of MANIFEST.csv in the given datasets, in file order."""
    with open(realdata / "MANIFEST.csv", newline="") as handle:
        return [
            RealPair(row["set"], _decodable(realdata / row["image"]), _decodable(realdata / row["mask"]))
            for row in csv.DictReader(handle)
            if row["set"] in datasets
        ]


def read_pair(pair: RealPair) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 frame and boolean mask of a real pair."""
    bgr = cv2.imread(str(pair.image), cv2.IMREAD_COLOR)
    grey = cv2.imread(str(pair.mask), cv2.IMREAD_GRAYSCALE)
    if bgr is None or grey is None:
        raise ValueError(f"{pair.image}: cannot read the frame or its mask {pair.mask}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), grey >= MASK_THRESHOLD


def classical_polyp_mask(params: ClassicalParams) -> Callable[[np.ndarray], np.ndarray]:
    """The classical proposer's polyp detector: RGB frame -> union of its polyp masks."""
    proposer = ClassicalProposer(params, (InstanceClass.POLYP,))

    def detect(rgb: np.ndarray) -> np.ndarray:
        union = np.zeros(rgb.shape[:2], bool)
        for d in proposer.detect(rgb):
            union |= d.mask
        return union

    return detect


def real_polyp_ious(
    pairs: Iterable[RealPair], detect: Callable[[np.ndarray], np.ndarray]
) -> Iterator[tuple[str, float]]:
    """(dataset, IoU) per real frame, reading one frame at a time."""
    for pair in pairs:
        rgb, truth = read_pair(pair)
        yield pair.dataset, mask_iou(detect(rgb), truth)


def mean_by_dataset(scores: Iterable[tuple[str, float]]) -> dict[str, tuple[int, float]]:
    """(frames, mean IoU) per dataset."""
    grouped: dict[str, list[float]] = defaultdict(list)
    for dataset, iou in scores:
        grouped[dataset].append(iou)
    return {dataset: (len(v), float(np.mean(v))) for dataset, v in grouped.items()}


def format_simulator(results: dict[ProposerBackend, Tallies]) -> str:
    """One table per backend: instances, mean IoU, proposals and false-positive rate per class."""
    lines = []
    for backend in sorted(results, key=lambda b: b.value):
        lines += [
            f"backend {backend.value}",
            f"  {'class':<10}{'instances':>10}{'mean IoU':>10}{'proposals':>11}{'FP rate':>9}",
        ]
        for cls in InstanceClass:
            t = results[backend].get(cls, ClassTally())
            lines.append(f"  {cls.value:<10}{t.instances:>10}{t.mean_iou:>10.3f}{t.proposals:>11}{t.fp_rate:>9.3f}")
    return "\n".join(lines)


def format_real(results: dict[str, tuple[int, float]]) -> str:
    lines = [f"  {'dataset':<14}{'frames':>7}{'polyp IoU':>11}"]
    lines += [f"  {name:<14}{n:>7}{iou:>11.3f}" for name, (n, iou) in results.items()]
    return "\n".join(lines)
