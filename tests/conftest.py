import numpy as np
import pytest

from dilic.agents import config


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def experiment(*overrides: str) -> config.Experiment:
    """The paper's experiment with ``field=value`` overrides."""
    return config.load(None, list(overrides))
