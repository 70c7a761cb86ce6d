"""Point-map packing (SPEC §3.16): 16 uniformly sampled views, the earliest repeated when fewer."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.rules.point_map_pack import MAP_SHAPE, pack_point_maps, sampled_indices


def _maps(n: int, dtype: type = np.float32) -> list[np.ndarray]:
    """Map i holds the value i everywhere, so a packed view tells which map it is."""
    return [np.full(MAP_SHAPE, i, dtype=dtype) for i in range(n)]


def _which(packed: np.ndarray) -> list[int]:
    assert (packed == packed[:1, :, :1, :1]).all(), "each view is one whole map"
    return [int(v) for v in packed[0, :, 0, 0]]


def test_fewer_maps_repeat_the_earliest_at_the_front():
    packed = pack_point_maps(_maps(3))
    assert packed.shape == (4, 16, 112, 112) and packed.dtype == np.float32
    assert _which(packed) == [0] * 13 + [0, 1, 2]  # map 0 in 14 slots, then maps 1 and 2


def test_many_maps_are_sampled_uniformly_with_first_and_last():
    indices = _which(pack_point_maps(_maps(40, np.float64)))
    assert indices == [0, 3, 5, 8, 10, 13, 16, 18, 21, 23, 26, 29, 31, 34, 36, 39]
    assert all(2 <= b - a <= 3 for a, b in zip(indices, indices[1:]))


@pytest.mark.parametrize("n", [1, 15, 16, 17, 31, 200])
def test_indices_increase_and_span_the_maps(n):
    indices = sampled_indices(n)
    assert len(indices) == 16 and indices[0] == 0 and indices[-1] == n - 1
    assert indices == sorted(indices) and (n < 16 or len(set(indices)) == 16)
    assert sampled_indices(16) == list(range(16))


def test_the_packed_views_are_the_maps_themselves():
    rng = np.random.default_rng(0)
    maps = [rng.standard_normal(MAP_SHAPE).astype(np.float16) for _ in range(5)]
    packed = pack_point_maps(maps, views=4)
    assert packed.dtype == np.float16
    assert [np.array_equal(packed[:, v], maps[i]) for v, i in enumerate([0, 1, 3, 4])] == [True] * 4


@pytest.mark.parametrize(
    ("maps", "message"),
    [
        ([], "no point maps"),
        ([np.zeros((4, 112, 111), np.float32)], "shape"),
        ([np.zeros((3, 112, 112), np.float32)], "shape"),
        ([np.zeros(MAP_SHAPE, np.uint8)], "float"),
        ([np.zeros(MAP_SHAPE, np.float32), np.zeros(MAP_SHAPE, np.float64)], "dtype float64 differs"),
    ],
)
def test_bad_maps_are_refused(maps, message):
    with pytest.raises(ValueError, match=message):
        pack_point_maps(maps)


def test_one_view_is_refused():
    with pytest.raises(ValueError, match="at least 2"):
        pack_point_maps(_maps(3), views=1)
