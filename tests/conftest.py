import numpy as np
import pytest

from offboard.model.params import VehicleParams


@pytest.fixture(scope="session")
def params() -> VehicleParams:
    return VehicleParams.load()


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
