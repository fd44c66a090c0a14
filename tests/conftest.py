"""Shared configuration of the test suite.

The suite is grouped by area: ``control/`` (design and controllers), ``sim/``, ``sitl/``, ``link/``
(link layer and the fly service's parts), ``api/`` (the Python API, its target generator and examples)
and ``e2e/`` (whole ``fly`` flights against the SITL); project-wide checks (imports, packaging, the
configuration resolver) sit in ``tests/`` itself.
This file sits in ``tests/`` without an ``__init__.py``, so pytest puts ``tests/`` on ``sys.path``
and the helper modules here (``_sitl_harness``, ``_virtual_time``) import from every area.

The suite runs on two pytest-xdist workers (``-n 2 --dist loadfile`` in pyproject.toml; ``-n 0`` runs it in
one process), each taking a whole test file at a time, so module fixtures are made once. Tests marked
``realtime`` run on the wall clock (a SITL or a link peer not in lockstep, MAVSDK, MAVProxy): a second
worker loading the cores would stall them the way a busy machine does, so each runs alone. The workers
share a readers-writer lock on a file: a realtime test takes it exclusively, every other test shared;
both pass a turnstile first, so a waiting realtime test is not starved by a stream of shared holders.
A worker keeps the exclusive lock from one realtime test to the next it runs, so a file of them is one
wait for the other worker, not one per test.
"""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Iterator
from pathlib import Path

import pytest

from quad_offboard.vehicle.params import VehicleParams, load_vehicle


@pytest.fixture(scope="session")
def params() -> VehicleParams:
    """The paper's vehicle (config/vehicles/paper.yaml, §4.1): the estimated parameters most tests design for."""
    return load_vehicle("paper")


def _lock_dir(config: pytest.Config) -> Path | None:
    """Where this run's lock files are: the workers' common base temporary directory, as the pytest-xdist
    docs share data between workers (pytest prunes old ones); None outside pytest-xdist."""
    if getattr(config, "workerinput", None) is None:
        return None
    return config._tmp_path_factory.getbasetemp().parent


@contextlib.contextmanager
def _cores(lock_dir: Path, exclusive: bool) -> Iterator[None]:
    with open(lock_dir / "turnstile", "a") as turnstile, open(lock_dir / "cores", "a") as cores:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(cores, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(cores, fcntl.LOCK_UN)


#: the exclusive lock this worker keeps while it runs consecutive realtime tests
_held: contextlib.ExitStack | None = None


def _realtime(item: pytest.Item | None) -> bool:
    return item is not None and item.get_closest_marker("realtime") is not None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    """Setup, call and teardown of a realtime test with no other test running (see the module doc)."""
    global _held
    lock_dir = _lock_dir(item.config)
    if lock_dir is None:
        return (yield)
    exclusive = _realtime(item)
    if _held is None:
        _held = contextlib.ExitStack()
        _held.enter_context(_cores(lock_dir, exclusive))
    try:
        return (yield)
    finally:
        if not (exclusive and _realtime(nextitem)):
            _held.close()
            _held = None
