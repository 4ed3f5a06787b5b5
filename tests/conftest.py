import numpy as np
import pytest


@pytest.fixture(scope="session")
def pendulum():
    from modemap.systems import pendulum as mod

    return mod.problem()


@pytest.fixture(scope="session")
def humanoid():
    from modemap.systems import humanoid as mod

    return mod.problem()


@pytest.fixture
def rng():
    return np.random.default_rng(0)
