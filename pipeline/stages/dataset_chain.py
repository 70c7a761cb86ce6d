"""The dataset stages in one call, for simulated recordings made outside the DAG.

The zero-shot stage re-simulates the test split's recordings under a domain shift and needs
them as an assembled dataset, labelled by the same rules from the shifted scene's annotations:
this runs the functions ``dvc repro`` runs, in the DAG's order, under one work directory
(sample, ingest, propose, review import, hulls, labels, split with a given assignment,
augment, point maps, assemble).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.config import Params
from pipeline.phantom.episode import RecordingSpec
from pipeline.stages.assemble import Inputs, assemble
from pipeline.stages.augment import augment
from pipeline.stages.hulls import hulls
from pipeline.stages.ingest import ingest
from pipeline.stages.labels import label
from pipeline.stages.pointmaps import pointmaps
from pipeline.stages.propose import propose
from pipeline.stages.review_import import review_import
from pipeline.stages.sample import write_sample
from pipeline.stages.split import write_split
from schemas.vocab import Split


def simulated_dataset(specs: list[RecordingSpec], params: Params, work: Path, split: Split) -> Path:
    """Simulate ``specs`` under ``params``, build their dataset with every recording in ``split``
    and return its folder (``work/endocausal``); ``work`` holds each stage's outputs."""
    raw, annotations, truth = work / "raw", work / "annotations", work / "groundtruth"
    ingested, proposals, review = work / "ingest", work / "proposals", work / "review"
    labels, split_dir, augmented, maps = work / "labels", work / "split", work / "augment", work / "pointmaps"
    ex = params.executor

    write_sample(params, raw, annotations, truth, specs)
    ingest(raw, ingested, params.ingest, ex)
    propose(ingested / "recordings.parquet", raw, proposals / "proposals.parquet", params.propose, ex)
    review_import(
        annotations,
        ingested,
        proposals / "proposals.parquet",
        review,
        params.review.model_copy(update={"format": "cvat"}),
    )
    hulls(review / "instances.parquet", labels / "hulls.parquet", ex)
    label(labels / "hulls.parquet", review, ingested, labels, params.labels, ex)
    write_split(
        {s.recording_id: split for s in specs},
        {s.recording_id: s.organ for s in specs},
        labels / "decisions.parquet",
        split_dir,
        source="the simulated recordings",
    )
    augment(
        split_dir / "assignments.parquet",
        labels / "hulls.parquet",
        review,
        ingested,
        raw,
        augmented,
        params.augment,
        params.labels,
        ex,
    )
    pointmaps(labels / "decisions.parquet", ingested, raw, maps, params.pointmaps, ex)
    dataset = work / "endocausal"
    assemble(Inputs(ingested, raw, review, labels, split_dir, augmented, maps, proposals), dataset, params)
    return dataset
