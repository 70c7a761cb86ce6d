"""map_episodes: the same results, in input order, in-process, on local processes and on Ray."""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import ray
from pydantic import ValidationError

from pipeline.config import ExecutorParams
from pipeline.core.executor import IN_FLIGHT_PER_WORKER, map_episodes, ray_session

# Ray workers cannot import this module (tests/ is on the driver's path only): ship it by value.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])

IN_PROCESS = ExecutorParams(workers=1)
PROCESSES = ExecutorParams(workers=2)
RAY = ExecutorParams(backend="ray", workers=2)


class EpisodeError(ValueError):
    """Stands in for a stage's own error (e.g. IngestError)."""


def _square(item: int) -> int:
    time.sleep(0.05 if item % 4 == 0 else 0)  # uneven durations: later items often finish first
    return item * item


def _fail_on(bad: int, item: int) -> int:
    if item == bad:
        raise EpisodeError(f"episode {item} is broken")
    return item


def _mark_started(directory: Path, item: int) -> int:
    (directory / str(item)).touch()
    return item


@pytest.fixture(scope="module")
def ray_instance() -> Iterator[None]:
    """One local Ray instance (2 CPUs) for the module, started and stopped by the executor."""
    with ray_session(RAY):
        yield
    assert not ray.is_initialized()


@pytest.fixture(params=[IN_PROCESS, PROCESSES, RAY], ids=["in-process", "processes", "ray"])
def executor(request: pytest.FixtureRequest) -> ExecutorParams:
    if request.param.backend == "ray":
        request.getfixturevalue("ray_instance")
    return request.param


def test_results_come_back_in_input_order(executor: ExecutorParams) -> None:
    assert list(map_episodes(_square, range(24), executor, desc="test")) == [item * item for item in range(24)]


def test_an_error_in_one_item_propagates_as_itself(executor: ExecutorParams) -> None:
    with pytest.raises(EpisodeError) as excinfo:
        list(map_episodes(functools.partial(_fail_on, 5), range(12), executor, desc="test"))
    assert excinfo.type is EpisodeError
    assert str(excinfo.value) == "episode 5 is broken"


@pytest.mark.parametrize("executor", [PROCESSES, RAY], ids=["processes", "ray"], indirect=True)
def test_in_flight_items_are_bounded(executor: ExecutorParams, tmp_path: Path) -> None:
    results = map_episodes(functools.partial(_mark_started, tmp_path), range(40), executor, desc="test")
    assert next(results) == 0
    time.sleep(1.0)  # ample time for every submitted item to start
    assert len(list(tmp_path.iterdir())) <= IN_FLIGHT_PER_WORKER * executor.workers + 1
    assert list(results) == list(range(1, 40))


def test_map_episodes_leaves_a_ray_instance_it_did_not_start(ray_instance: None) -> None:
    with ray_session(RAY):
        assert list(map_episodes(_square, [3], RAY, desc="test")) == [9]
    assert ray.is_initialized()


@pytest.mark.parametrize("address", ["auto", "head.lab:6379", "ray://10.1.2.3:10001"])
def test_ray_address_accepts_cluster_addresses(address: str) -> None:
    assert ExecutorParams(backend="ray", ray_address=address).ray_address == address


@pytest.mark.parametrize("address", ["", "head.lab", "http://head.lab:8265"])
def test_ray_address_rejects_other_strings(address: str) -> None:
    with pytest.raises(ValidationError, match="ray_address"):
        ExecutorParams(backend="ray", ray_address=address)
