import numpy as np
import pytest

from dilic.agents import config


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def procs(tmp_path):
    """``dilic`` processes of a test (tests/procs.py), all ended when it ends."""
    from .procs import Procs

    p = Procs(tmp_path)
    yield p
    p.close()


# short trials (1-2 s) for the runs of integration tests, as dilic options
SHORT = ["--set", "T=2.0", "--set", 'trial_length={kind="uniform", low=1.0, high=2.0}']


def experiment(*overrides: str) -> config.Experiment:
    """The paper's experiment with ``field=value`` overrides."""
    return config.load(None, list(overrides))


def cli_overrides(cli_args: list[str]) -> list[str]:
    """``--iterations 2 --set X=Y ...`` as overrides: ``["iterations=2", "X=Y", ...]``."""
    it = iter(cli_args)
    return [v if a == "--set" else f"{a.lstrip('-')}={v}" for a, v in zip(it, it)]


def simulated_metrics(cli_args: list[str], out) -> str:
    """metrics.csv of ``dilic simulate CLI_ARGS`` (options --set/--iterations/--dt/--seed), run in-process."""
    from dilic.agents.services.simulate import simulate

    simulate(experiment=experiment(*cli_overrides(cli_args)), out=out)
    return (out / "metrics.csv").read_text()


def make_test_ca(folder, *names: str, hosts: str = "") -> None:
    """deploy/secure/make-test-ca.sh FOLDER NAMES... (``hosts``: its DILIC_CERT_HOSTS)."""
    import os
    import subprocess
    from pathlib import Path

    script = Path(__file__).parent.parent / "deploy" / "secure" / "make-test-ca.sh"
    subprocess.run(["sh", str(script), str(folder), *names], env={**os.environ, "DILIC_CERT_HOSTS": hosts},
                   check=True, capture_output=True)
