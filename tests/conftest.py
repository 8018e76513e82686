from offboard.jit import configure

configure()  # numba's cache folder (offboard/jit.py), before any test module imports a kernel

import fcntl
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from offboard.model.params import VehicleParams


@pytest.fixture(scope="session")
def params() -> VehicleParams:
    return VehicleParams.load()


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


# ---------------------------------------------------------------- the two-core budget (pytest-xdist)
# The README's test command runs two workers. Tests marked ``exclusive`` (they load the CPU on purpose,
# or assert real-time margins a neighbour's load would eat) run alone: a readers-writer lock over
# files shared by the workers of one run, every other test a reader. The gate makes it fair: a waiting
# exclusive test holds it, so the other worker starts nothing new until that test has run.
@contextmanager
def _share(exclusive: bool):
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if not run:  # one process: nothing runs beside the test
        yield
        return
    base = Path(tempfile.gettempdir()) / f"ilqr-offboard-tests-{run}"
    with open(f"{base}.gate", "a+") as gate, open(f"{base}.lock", "a+") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    with _share(item.get_closest_marker("exclusive") is not None):  # setup, call and teardown
        yield
