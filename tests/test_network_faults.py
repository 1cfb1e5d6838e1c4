"""Network faults between hosts, through a fault-injecting TCP proxy: every byte
between agent 2 and the rest of the team passes through it (clients of a router)."""

from __future__ import annotations

import csv
import time

import pytest

from .conftest import simulated_metrics
from .procs import free_port, wait_until
from .tcpproxy import Proxy

pytestmark = pytest.mark.integration

ARGS = ["--iterations", "3", "--dt", "0.002", "--set", "T=4.0", "--set", 'trial_length={kind="fixed"}']


def start_team(procs, tmp_path, proxy_kw):
    router = free_port()
    r = procs.start("router", "--listen", f"tcp/127.0.0.1:{router}", name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    proxy = Proxy(("127.0.0.1", router), **proxy_kw)
    out = tmp_path / "run"
    co = procs.start("coordinator", *ARGS, "--mode", "client", "--connect", f"tcp/127.0.0.1:{router}",
                     "--out", str(out), "--verbose", name="co")
    a1 = procs.start("agent", "--id", "1", "--mode", "client", "--connect", f"tcp/127.0.0.1:{router}", name="a1")
    a2 = procs.start("agent", "--id", "2", "--mode", "client", "--connect", f"tcp/127.0.0.1:{proxy.port}", name="a2")
    return proxy, co, out, (a1, a2)


def finish(procs, proxy, co, agents):
    try:
        assert procs.wait(co, 240) == 0, procs.log(co)
        for a in agents:
            assert procs.wait(a, 30) == 0, procs.log(a)
    finally:
        proxy.close()


def test_delay_with_jitter_gives_the_same_numbers_only_slower(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, dict(delay=0.002, jitter=0.0015))
    finish(procs, proxy, co, agents)
    assert proxy.forwarded > 0
    assert (out / "metrics.csv").read_text() == simulated_metrics(ARGS, tmp_path / "sim")


def test_a_stall_shorter_than_the_watchdog_changes_nothing(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, {})
    wait_until(lambda: "trial 2: started" in procs.log(co), 120, "trial 2 to start")
    proxy.paused.set()
    time.sleep(0.5)  # the watchdog is 1 s
    proxy.paused.clear()
    finish(procs, proxy, co, agents)
    assert (out / "metrics.csv").read_text() == simulated_metrics(ARGS, tmp_path / "sim")


def test_a_partition_longer_than_the_watchdog_ends_the_trial_early_and_nothing_hangs(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, {})
    wait_until(lambda: "trial 2: started" in procs.log(co), 120, "trial 2 to start")
    time.sleep(0.2)
    proxy.paused.set()
    time.sleep(3.0)  # longer than the 1 s watchdog, shorter than zenoh's 10 s lease
    proxy.paused.clear()
    finish(procs, proxy, co, agents)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 6
    cut = [r for r in rows if r["iteration"] == "2"]
    assert len({(r["status"], r["samples"]) for r in cut}) == 1, cut  # one end for the team
    assert cut[0]["status"].startswith("timeout: agent ") and "had no state from agent" in cut[0]["status"], cut
    assert int(cut[0]["samples"]) < 2000, cut
    assert all(r["status"] == "complete" for r in rows if r["iteration"] == "3"), rows


def test_a_partition_longer_than_the_lease_ends_the_trial_and_the_team_reforms(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, {})
    wait_until(lambda: "trial 2: started" in procs.log(co), 120, "trial 2 to start")
    time.sleep(0.2)
    proxy.paused.set()
    # zenoh's lease is 10 s: the router closes agent 2's link, and its presence goes
    wait_until(lambda: "agent 2: gone (its process ended" in procs.log(co), 20, "the lease to end")
    time.sleep(1.0)
    proxy.paused.clear()
    finish(procs, proxy, co, agents)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 6
    cut = {r["agent"]: r for r in rows if r["iteration"] == "2"}
    assert cut["1"]["status"] == cut["2"]["status"] and cut["1"]["samples"] == cut["2"]["samples"], cut
    assert cut["1"]["status"].startswith(("timeout: agent 1 had no state from agent 2", "lost: agent 2")), cut
    assert int(cut["2"]["samples"]) < 2000, cut
    assert all(r["status"] == "complete" for r in rows if r["iteration"] == "3"), rows
