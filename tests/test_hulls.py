"""Convex-hull stage: hand-computed hulls, dropped instances, batch vs per-geometry, the table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import ExecutorParams, load_params
from pipeline.core.hulls import convex_hulls
from pipeline.stages.hulls import hulls
from schemas.records import Hull, InstanceAnnotation
from schemas.tables import read_records, write_table
from schemas.vocab import InstanceClass, ReviewStatus

CONCAVE = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 1.0], [0.0, 4.0]]
SQUARE_CW = [[10.0, 20.0], [10.0, 40.0], [30.0, 40.0], [30.0, 20.0]]
COLLINEAR = [[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]]


def _annotation(annotation_id: str, polygon: list[list[float]], **changes: Any) -> InstanceAnnotation:
    fields: dict[str, Any] = dict(
        annotation_id=annotation_id,
        recording_id="rec-a",
        frame_index=0,
        instance_class="polyp",
        track_id=0,
        polygon=polygon,
        source="cvat-video-1.1",
        review_status="added",
    )
    fields.update(changes)
    if fields["review_status"] != "added":
        fields.setdefault("proposal_id", f"p-{annotation_id}")
    return InstanceAnnotation(**fields)


def _executor(workers: int) -> ExecutorParams:
    return load_params("params.yaml").executor.model_copy(update={"workers": workers})


@pytest.fixture
def instances(tmp_path: Path) -> Path:
    """Two recordings' reviewed instances: kept, deleted and degenerate ones."""
    rows = [
        _annotation("a-concave", CONCAVE, frame_index=2, review_status="edited", needs_review=True),
        _annotation("a-square", SQUARE_CW, frame_index=1, instance_class="stenosis", opening_shape="circular"),
        _annotation("a-deleted", SQUARE_CW, frame_index=1, review_status="deleted"),
        _annotation("a-line", COLLINEAR, frame_index=3, instance_class="ulcer"),
        _annotation("b-square", SQUARE_CW, recording_id="rec-b", track_id=4, review_status="accepted"),
        _annotation("b-point", [[5.0, 5.0]] * 3, recording_id="rec-b", frame_index=7, instance_class="lumen"),
    ]
    path = tmp_path / "review" / "instances.parquet"
    path.parent.mkdir()
    write_table(rows, InstanceAnnotation, path)
    return path


def test_concave_polygon_gives_its_convex_hull_counter_clockwise_and_open() -> None:
    (hull,) = convex_hulls([_annotation("a", CONCAVE)])
    assert hull.hull == [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]], "the notch (2, 1) is gone"
    assert hull.hull[0] != hull.hull[-1], "the closing point is not repeated"
    assert shapely.is_ccw(shapely.LinearRing(hull.hull))
    assert hull.area == 16.0


def test_square_centroid_area_bbox_and_copied_fields() -> None:
    (hull,) = convex_hulls([_annotation("s", SQUARE_CW, track_id=3, review_status="accepted", needs_review=True)])
    assert (hull.centroid_x, hull.centroid_y, hull.area) == (20.0, 30.0, 400.0)
    assert hull.bbox == [10.0, 20.0, 20.0, 20.0]
    assert sorted(map(tuple, hull.hull)) == sorted(map(tuple, SQUARE_CW))
    assert shapely.is_ccw(shapely.LinearRing(hull.hull)), "a clockwise input comes out counter-clockwise"
    assert (hull.annotation_id, hull.track_id, hull.instance_class) == ("s", 3, InstanceClass.POLYP)
    assert (hull.review_status, hull.needs_review) == (ReviewStatus.ACCEPTED, True)


def test_deleted_and_degenerate_instances_get_no_hull() -> None:
    rows = [
        _annotation("deleted", SQUARE_CW, review_status="deleted"),
        _annotation("line", COLLINEAR),
        _annotation("point", [[1.0, 1.0]] * 3),
        _annotation("kept", CONCAVE),
    ]
    assert [h.annotation_id for h in convex_hulls(rows)] == ["kept"]
    assert convex_hulls(rows[:3]) == []
    assert convex_hulls([]) == []


def test_hull_rejects_a_deleted_status_a_closed_or_clockwise_ring() -> None:
    (hull,) = convex_hulls([_annotation("s", SQUARE_CW)])
    fields = hull.model_dump()
    for changes in ({"review_status": "deleted"}, {"hull": hull.hull + hull.hull[:1]}, {"hull": hull.hull[::-1]}):
        with pytest.raises(ValueError):
            Hull(**{**fields, **changes})


def test_batch_equals_shapely_per_geometry() -> None:
    rng = np.random.default_rng(7)
    polygons = [rng.uniform(0, 320, size=(int(rng.integers(3, 12)), 2)).round(1).tolist() for _ in range(60)]
    batch = convex_hulls([_annotation(f"r{i}", polygon) for i, polygon in enumerate(polygons)])
    assert len(batch) == len(polygons)
    for hull, polygon in zip(batch, polygons):
        single = shapely.orient_polygons(shapely.Polygon(polygon).convex_hull, exterior_cw=False)
        assert hull.hull == [list(xy) for xy in single.exterior.coords[:-1]]
        assert (hull.centroid_x, hull.centroid_y) == (single.centroid.x, single.centroid.y)
        assert hull.area == single.area
        x0, y0, x1, y1 = single.bounds
        assert hull.bbox == [x0, y0, x1 - x0, y1 - y0]


def test_stage_writes_every_recording_and_reports_what_it_dropped(instances: Path, tmp_path: Path) -> None:
    out = tmp_path / "labels" / "hulls.parquet"
    summary = hulls(instances, out, _executor(1))
    rows = read_records(out, Hull)
    assert [(h.recording_id, h.annotation_id) for h in rows] == [
        ("rec-a", "a-square"),
        ("rec-a", "a-concave"),
        ("rec-b", "b-square"),
    ]
    assert (summary.recordings, summary.deleted, summary.degenerate) == (2, 1, ["a-line", "b-point"])
    assert dict(summary.per_class) == {"polyp": 2, "stenosis": 1}
    assert "3 hulls" in str(summary) and "2 degenerate dropped: a-line, b-point" in str(summary)


def test_stage_bytes_are_deterministic_across_runs_and_workers(instances: Path, tmp_path: Path) -> None:
    one, two = tmp_path / "one.parquet", tmp_path / "two.parquet"
    hulls(instances, one, _executor(1))
    hulls(instances, two, _executor(2))
    first = one.read_bytes()
    assert first == two.read_bytes()
    hulls(instances, one, _executor(1))
    assert one.read_bytes() == first


def test_cli_writes_the_table(instances: Path, tmp_path: Path) -> None:
    params = yaml.safe_load(Path("params.yaml").read_text())
    params["executor"]["workers"] = 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    out = tmp_path / "labels" / "hulls.parquet"
    args = ["hulls", "--instances", str(instances), "--out", str(out), "--params", str(tmp_path / "params.yaml")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "hulls: 2 recordings, 3 hulls" in result.output and str(out) in result.output
    assert len(read_records(out, Hull)) == 3
