"""Writing a table group by group gives the same rows as writing it at once."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from schemas.records import FrameRecord
from schemas.tables import read_records, write_table, write_table_by_group
from schemas.vocab import MotionAction


def _frames(recording: str, n: int) -> list[FrameRecord]:
    return [
        FrameRecord(
            recording_id=recording,
            frame_index=i,
            timestamp_s=i / 20,
            action=MotionAction.STOP,
            motor_yaw=0,
            motor_pitch=0,
            motor_axial_a=0,
            motor_axial_b=0,
        )
        for i in reversed(range(n))
    ]


def test_groups_equal_the_whole(tmp_path):
    groups = [_frames("a", 5), [], _frames("b", 3)]
    write_table_by_group(iter(groups), FrameRecord, tmp_path / "g.parquet")
    write_table([r for g in groups for r in g], FrameRecord, tmp_path / "w.parquet")
    assert read_records(tmp_path / "g.parquet", FrameRecord) == read_records(tmp_path / "w.parquet", FrameRecord)
    assert pq.read_table(tmp_path / "g.parquet").schema == pq.read_table(tmp_path / "w.parquet").schema


def test_out_of_order_groups_fail_and_write_nothing(tmp_path):
    with pytest.raises(ValueError, match="groups out of order: recording_id 'a' after 'b'"):
        write_table_by_group([_frames("b", 2), _frames("a", 2)], FrameRecord, tmp_path / "g.parquet")
    assert not list(tmp_path.iterdir())
