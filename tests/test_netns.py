"""Separate machines: coordinator and agents each in its own network namespace,
over TCP between the namespaces, give the numbers of the in-process simulation."""

from __future__ import annotations

import shutil

import pytest

from .conftest import cli_overrides, experiment, make_test_ca, simulated_metrics
from .netns import Hosts, why_not

pytestmark = pytest.mark.integration

REASON = why_not()


@pytest.fixture
def hosts():
    if REASON:
        pytest.skip(f"no network namespaces here: {REASON}")
    h = Hosts(["c", "a1", "a2", "a3"])
    yield h
    h.close()


@pytest.mark.parametrize("mode", ["peer", "client", "lockdown"])
def test_agents_on_separate_hosts(hosts, procs, tmp_path, mode):
    """peer: agents connect to the coordinator and to each other (each listens);
    client: a router on its own host, everyone else a client of it;
    lockdown: the same over mutual TLS, the router holding the team's access-control list."""
    if mode == "lockdown" and shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make the test certificates")
    args = ["--iterations", "2", "--dt", "0.002", "--set", "T=3.0", "--set", 'trial_length={kind="uniform", low=1.5, high=3.0}',
            "--set", "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}]"]
    out = tmp_path / "run"
    c = hosts.addr["c"]
    if mode == "peer":
        co = procs.start("coordinator", *args, "--listen", f"tcp/{c}:7447", "--out", str(out), name="co",
                         prefix=hosts.prefix("c"))
        agents = [procs.start("agent", "--id", str(i), "--connect", f"tcp/{c}:7447",
                              "--listen", f"tcp/{hosts.addr[f'a{i}']}:7447", name=f"a{i}", prefix=hosts.prefix(f"a{i}"))
                  for i in (1, 2)]
    elif mode == "lockdown":
        router = hosts.addr["a3"]
        certs, conf = tmp_path / "certs", tmp_path / "lockdown"
        make_test_ca(certs, "router", "coordinator", "operator", "agent-1", "agent-2", hosts=router)
        (tmp_path / "exp.toml").write_text(experiment(*cli_overrides(args)).to_toml())
        p = procs.start("lockdown", str(tmp_path / "exp.toml"), "--certs", str(certs), "--out", str(conf),
                        "--endpoint", f"tls/{router}:7447", name="lockdown")
        assert procs.wait(p, 60) == 0, procs.log(p)
        procs.start("router", "--zenoh-config", str(conf / "router.json5"), name="router", prefix=hosts.prefix("a3"))
        co = procs.start("coordinator", str(tmp_path / "exp.toml"), "--zenoh-config", str(conf / "coordinator.json5"),
                         "--out", str(out), name="co", prefix=hosts.prefix("c"))
        agents = [procs.start("agent", "--id", str(i), "--zenoh-config", str(conf / f"agent-{i}.json5"),
                              name=f"a{i}", prefix=hosts.prefix(f"a{i}")) for i in (1, 2)]
    else:
        router = hosts.addr["a3"]
        procs.start("router", "--listen", f"tcp/{router}:7447", name="router", prefix=hosts.prefix("a3"))
        # clients started before their router keep trying to connect (no wait needed here)
        co = procs.start("coordinator", *args, "--mode", "client", "--connect", f"tcp/{router}:7447",
                         "--out", str(out), name="co", prefix=hosts.prefix("c"))
        agents = [procs.start("agent", "--id", str(i), "--mode", "client", "--connect", f"tcp/{router}:7447",
                              name=f"a{i}", prefix=hosts.prefix(f"a{i}")) for i in (1, 2)]
    assert procs.wait(co, 180) == 0, procs.log(co)
    for a in agents:
        assert procs.wait(a, 30) == 0, procs.log(a)
    assert (out / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
