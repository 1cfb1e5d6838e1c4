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


@pytest.fixture
def flood_hosts():
    if REASON:
        pytest.skip(f"no network namespaces here: {REASON}")
    h = Hosts(["router", "stranger", "member"], net=8)
    yield h
    h.close()


def test_a_rate_limit_per_source_keeps_a_handshake_flood_from_holding_members_out(flood_hosts, procs, tmp_path):
    """Issue 23 item 1: a stranger with no credential opens 50 TLS connections a second to
    the router (the first bytes of a handshake, then close). Zenoh's TLS listener pauses
    100 ms after each failed handshake, so without a limit a member's new session does not
    open within 2 s while the flood lasts. With docs/reliability.md's nft rule on the
    router's host (2 new connections a second per source, a burst of 4), it opens within
    2 s, every time, during the flood and right after it."""
    import subprocess
    import sys
    import time

    from .netns import FLOOD, NFT_RULES, OPEN

    if shutil.which("nft") is None:
        pytest.skip("nftables (nft) is needed for the rule: apt-get install nftables (make install does, as root)")
    hosts, port = flood_hosts, 7447
    router = hosts.addr["router"]
    certs, conf = tmp_path / "certs", tmp_path / "lockdown"
    make_test_ca(certs, "router", "coordinator", "operator", "agent-1", "agent-2", hosts=router)
    p = procs.start("lockdown", "--certs", str(certs), "--out", str(conf), "--endpoint", f"tls/{router}:{port}",
                    name="lockdown")
    assert procs.wait(p, 60) == 0, procs.log(p)
    r = procs.start("router", "--zenoh-config", str(conf / "router.json5"), name="router", prefix=hosts.prefix("router"))
    from .procs import wait_until

    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")

    def opens(during: float) -> list[str]:
        """A member's session opened every 0.5 s for ``during`` s while 50 connections a second come."""
        flood = subprocess.Popen([*hosts.prefix("stranger"), sys.executable, "-c", FLOOD, router, str(port), "50",
                                  str(during)], stdout=subprocess.PIPE, text=True)
        got, t0 = [], time.monotonic()  # each: the seconds zenoh.open took in a fresh process
        try:
            time.sleep(1.0)  # the flood under way
            while time.monotonic() - t0 < during + 3:  # and 3 s after it
                out = subprocess.run([*hosts.prefix("member"), sys.executable, "-c", OPEN, str(conf / "operator.json5")],
                                     capture_output=True, text=True, timeout=60).stdout.strip()
                got.append(out)
                time.sleep(0.5)
        finally:
            flood.communicate(timeout=60)
        return got

    def slow(outs: list[str]) -> list[str]:
        return [o for o in outs if o.startswith("fail") or float(o) >= 2.0]

    unprotected = opens(6.0)
    assert slow(unprotected), f"the flood did not hold a member out: {unprotected} (the test cannot tell the rule's effect)"
    wait_until(lambda: subprocess.run([*hosts.prefix("member"), sys.executable, "-c", OPEN, str(conf / "operator.json5")],
                                      capture_output=True, text=True, timeout=60).stdout.strip() < "1", 40,
               "the router to recover from the flood")  # a time below 1 s, not "fail ..."
    for rule in NFT_RULES:
        subprocess.run([*hosts.prefix("router"), "nft", rule.format(port=port)], check=True)
    protected = opens(6.0)
    assert len(protected) >= 4 and not slow(protected), (protected, unprotected)


def test_a_bound_per_source_keeps_a_credentials_sessions_from_filling_the_router(flood_hosts, procs, tmp_path):
    """Issue 23 item 6: Zenoh bounds the sessions of a router (max_sessions), not those of
    one credential, and any certificate of the team's CA opens sessions, a roleless one
    too. Here the router's bound is lowered to 50: a stranger with a roleless certificate
    opens 60 sessions from one address and fills it, and a member's session is refused.
    With docs/reliability.md's second rule on the router's host (16 connections open at
    once per source address), the stranger gets 16 and the member gets in."""
    import json
    import os
    import signal
    import subprocess
    import sys

    from .netns import HOLD, NFT_SESSION_RULES, OPEN
    from .procs import read_line, wait_until

    if shutil.which("nft") is None:
        pytest.skip("nftables (nft) is needed for the rule: apt-get install nftables (make install does, as root)")
    hosts, port = flood_hosts, 7447
    router = hosts.addr["router"]
    certs, conf = tmp_path / "certs", tmp_path / "lockdown"
    make_test_ca(certs, "router", "coordinator", "operator", "agent-1", "agent-2", "agent-3", hosts=router)
    p = procs.start("lockdown", "--certs", str(certs), "--out", str(conf), "--endpoint", f"tls/{router}:{port}",
                    name="lockdown")
    assert procs.wait(p, 60) == 0, procs.log(p)
    rc = json.loads((conf / "router.json5").read_text())
    rc["transport"]["unicast"]["max_sessions"] = 50
    (conf / "router.json5").write_text(json.dumps(rc))
    rogue = json.loads((conf / "agent-1.json5").read_text())
    tls = rogue["transport"]["link"]["tls"]
    tls["connect_certificate"], tls["connect_private_key"] = str(certs / "agent-3.pem"), str(certs / "agent-3.key")
    (tmp_path / "rogue.json5").write_text(json.dumps(rogue))

    def attempt(n: int) -> tuple[list[str], str]:
        """(opened, failed) of the stranger's 60 sessions, and a member's zenoh.open beside them."""
        r = procs.start("router", "--zenoh-config", str(conf / "router.json5"), name=f"router{n}",
                        prefix=hosts.prefix("router"))
        wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
        holder = subprocess.Popen([*hosts.prefix("stranger"), sys.executable, "-c", HOLD, str(tmp_path / "rogue.json5"),
                                   "60"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            held = read_line(holder, 120, "the stranger's sessions to open").split()
            member = subprocess.run([*hosts.prefix("member"), sys.executable, "-c", OPEN, str(conf / "operator.json5")],
                                    capture_output=True, text=True, timeout=60).stdout.strip()
        finally:
            holder.stdin.close()
            try:
                holder.wait(timeout=30)
            except subprocess.TimeoutExpired:
                holder.kill()
                holder.wait()
            os.killpg(r.pid, signal.SIGTERM)
            r.wait(timeout=30)
        return held, member

    held, member = attempt(0)
    assert held == ["50", "10"] and member.startswith("fail"), (held, member)  # the threat, without the rule
    for rule in NFT_SESSION_RULES:
        subprocess.run([*hosts.prefix("router"), "nft", rule.format(port=port, most=16)], check=True)
    held, member = attempt(1)
    assert held == ["16", "44"], held
    assert not member.startswith("fail") and float(member) < 2.0, member
