"""Network faults between hosts, through a fault-injecting TCP proxy: every byte
between agent 2 and the rest of the team passes through it (clients of a router)."""

from __future__ import annotations

import csv
import time

import pytest

from .conftest import simulated_metrics
from .procs import free_port, wait_until
from .tcpproxy import Proxy
from .teamwatch import TeamWatch

pytestmark = pytest.mark.integration

ARGS = ["--iterations", "3", "--dt", "0.002", "--set", "T=4.0", "--set", 'trial_length={kind="fixed"}']


def start_team(procs, tmp_path, proxy_kw, agent_args=(), args=ARGS):
    router = free_port()
    r = procs.start("router", "--listen", f"tcp/127.0.0.1:{router}", name="router")
    wait_until(lambda: "router listening" in procs.log(r), 30, "the router to listen")
    proxy = Proxy(("127.0.0.1", router), **proxy_kw)
    out = tmp_path / "run"
    co = procs.start("coordinator", *args, "--mode", "client", "--connect", f"tcp/127.0.0.1:{router}",
                     "--out", str(out), "--verbose", name="co")
    a1 = procs.start("agent", "--id", "1", "--mode", "client", "--connect", f"tcp/127.0.0.1:{router}", *agent_args,
                     name="a1")
    a2 = procs.start("agent", "--id", "2", "--mode", "client", "--connect", f"tcp/127.0.0.1:{proxy.port}", *agent_args,
                     name="a2")
    proxy.router = router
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


# trials of 8 s at dt = 2 ms (4000 samples): a stall early in trial 2 leaves more of it than a
# status period (0.5 s) after it
STALL_ARGS = ["--iterations", "3", "--dt", "0.002", "--set", "T=8.0", "--set", 'trial_length={kind="fixed"}']


def stall_in_trial_2(procs, proxy, seconds):
    """Pauses agent 2's link for ``seconds`` once both agents are 200 samples into trial 2;
    returns the statuses of agent 1 (not behind the proxy) seen before and just after."""
    with TeamWatch(f"tcp/127.0.0.1:{proxy.router}") as watch:
        before = watch.wait_at(2, 200, 120)[1]
        proxy.paused.set()
        time.sleep(seconds)  # the stall itself (not a wait for anything)
        proxy.paused.clear()
        after = watch.first_after(1, time.monotonic(), 10)
    return before, after


def test_a_stall_shorter_than_the_watchdog_changes_nothing(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, {}, args=STALL_ARGS)
    before, after = stall_in_trial_2(procs, proxy, 0.5)  # the watchdog is 1 s
    finish(procs, proxy, co, agents)
    # it landed inside trial 2: running before it and still after it, which then ran whole
    assert before.iteration == after.iteration == 2 and before.running and after.running, (before, after)
    assert before.sample < 4000 and after.sample < 4000
    assert (out / "metrics.csv").read_text() == simulated_metrics(STALL_ARGS, tmp_path / "sim")


def test_the_same_stall_longer_than_a_shorter_watchdog_ends_the_trial_as_a_timeout(procs, tmp_path):
    proxy, co, out, agents = start_team(procs, tmp_path, {}, agent_args=["--watchdog", "0.3"], args=STALL_ARGS)
    before, after = stall_in_trial_2(procs, proxy, 0.5)
    finish(procs, proxy, co, agents)
    assert before.iteration == 2 and before.running, before
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    cut = [r for r in rows if r["iteration"] == "2"]
    assert len({(r["status"], r["samples"]) for r in cut}) == 1, cut  # one end for the team
    status, samples = cut[0]["status"], int(cut[0]["samples"])
    assert status.startswith("timeout: agent ") and "had no state from agent" in status and "for 0.3 s" in status, cut
    assert before.sample <= samples < 4000, (cut, before)
    assert all(r["status"] == "complete" and r["samples"] == "4000" for r in rows if r["iteration"] != "2"), rows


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
