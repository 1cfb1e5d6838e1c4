import numpy as np
import pytest

from dilic.agents import config


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def experiment(*overrides: str) -> config.Experiment:
    """The paper's experiment with ``field=value`` overrides."""
    return config.load(None, list(overrides))


def simulated_metrics(cli_args: list[str], out) -> str:
    """metrics.csv of ``dilic simulate CLI_ARGS`` (options --set/--iterations/--dt/--seed), run in-process."""
    from dilic.agents.simulate import simulate

    overrides = []
    it = iter(cli_args)
    for a in it:
        v = next(it)
        overrides.append(v if a == "--set" else f"{a.lstrip('-')}={v}")
    simulate(experiment=experiment(*overrides), out=out)
    return (out / "metrics.csv").read_text()
