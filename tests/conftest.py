import os

import numpy as np
import pytest

from dilic.agents import config


# Silent skips. Under DILIC_NO_SKIP=1 (set by `make test`, so CI runs with it) a test that skips
# fails instead, with its reason: every skip in this suite guards a promised feature (the arms
# extra's Pinocchio and MuJoCo, recordings, the live view, the cluster extra, openssl for the
# lockdown, network namespaces for the tests across hosts, nftables for the firewall rule's test,
# GNU Octave for the MATLAB export),
# and `make install` or CI provides what each needs. ALLOWED_SKIPS names, by a piece of its
# reason, a skip that may stay one: none here. The network-namespace test needs root, and CI
# runs as root (uid 0), so it is not optional there. A machine that lacks something on purpose
# runs `make test DILIC_NO_SKIP=0`, or allows a reason for one run with
# DILIC_ALLOW_SKIP="reason, reason".
ALLOWED_SKIPS: dict[str, str] = {}


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def _refused_skip(report) -> str | None:
    """The reason of a skip that DILIC_NO_SKIP=1 turns into a failure, or None."""
    if os.environ.get("DILIC_NO_SKIP", "") in ("", "0") or not report.skipped or hasattr(report, "wasxfail"):
        return None
    reason = _skip_reason(report)
    allowed = [*ALLOWED_SKIPS, *(r.strip() for r in os.environ.get("DILIC_ALLOW_SKIP", "").split(",") if r.strip())]
    if any(a in reason for a in allowed):
        return None
    return reason


def _fail_instead(report, reason: str) -> None:
    report.outcome = "failed"
    report.longrepr = (f"skipped under DILIC_NO_SKIP=1, which fails the skip of a promised feature: {reason}\n"
                       "(give the test what it needs, or see ALLOWED_SKIPS in tests/conftest.py)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    reason = _refused_skip(report)
    if reason is not None:
        _fail_instead(report, reason)


_SKIPPED_MODULES: list[tuple[str, str]] = []  # (module, reason) refused under DILIC_NO_SKIP=1


def pytest_collectreport(report):
    # a module that skips as a whole (pytest.importorskip at its top): a failed collection would
    # stop the whole run before any test, so the skip is kept and the run fails at its end
    reason = _refused_skip(report)
    if reason is not None:
        _SKIPPED_MODULES.append((report.nodeid, reason))


def pytest_terminal_summary(terminalreporter):
    if _SKIPPED_MODULES:
        terminalreporter.section("skipped under DILIC_NO_SKIP=1: the run fails", sep="=", red=True)
        for nodeid, reason in _SKIPPED_MODULES:
            terminalreporter.line(f"{nodeid}: {reason}", red=True)


def pytest_sessionfinish(session, exitstatus):
    if _SKIPPED_MODULES and exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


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


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS 2 domain of the test's own, discovery on this host only (the ros2 extra needed)."""
    import random

    pytest.importorskip("rclpy", reason="the ros2 extra (ROS 2 Kilted's rclpy wheels): make install installs it")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.randint(1, 200)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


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


def as_stored(x) -> np.ndarray:
    """``x`` as a default trial file keeps it: each number's nearest float32, read back as float64."""
    return np.asarray(x).astype(np.float32).astype(np.float64)


def trial_files(folder) -> dict[str, bytes]:
    """The trial files of a results folder, by name: compared byte for byte, they are equal
    exactly when the trials' float64 numbers are (each array's sha256 is in the file).
    Fails on a folder with none, so that two empty folders are not taken as equal runs."""
    files = {p.name: p.read_bytes() for p in sorted((folder / "trials").glob("trial-*.zip"))}
    assert files, f"{folder}: no trials/trial-*.zip"
    return files


def make_test_ca(folder, *names: str, hosts: str = "") -> None:
    """deploy/secure/make-test-ca.sh FOLDER NAMES... (``hosts``: its DILIC_CERT_HOSTS)."""
    import os
    import subprocess
    from pathlib import Path

    script = Path(__file__).parent.parent / "deploy" / "secure" / "make-test-ca.sh"
    subprocess.run(["sh", str(script), str(folder), *names], env={**os.environ, "DILIC_CERT_HOSTS": hosts},
                   check=True, capture_output=True)
