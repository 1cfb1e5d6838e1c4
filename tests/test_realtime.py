"""Integration: trials paced by the wall clock over Zenoh (issue 10)."""

from __future__ import annotations

import csv
import io
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from dilic.agents.core.metrics import COLUMNS, TIMING_COLUMNS

from .conftest import SHORT, simulated_metrics
from .procs import free_port, free_ports, wait_until
from .teamwatch import TeamWatch, endpoint_of

pytestmark = pytest.mark.integration



def rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def fixed_columns(text: str) -> list[list[str]]:
    return [[r[c] for c in COLUMNS] for r in csv.DictReader(io.StringIO(text))]


def started(log: str) -> dict[int, tuple[float, int]]:
    """Per trial, when the coordinator logged its start (s, on its clock) and its drawn samples."""
    from datetime import datetime

    out = {}
    for line in log.splitlines():
        m = re.match(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) .* trial (\d+): started, (\d+) samples", line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out[int(m.group(2))] = (t, int(m.group(3)))
    return out


START = 0.25  # s from a trial's start message to its t0 (README, "Real time: paced trials")


def assert_paced(rows_, rate: float, keeps_rate: bool = True) -> None:
    """Every row of a paced run: a period per sample, the median lateness under one period,
    and (``keeps_rate``) fewer than 1 % of the periods missed per agent."""
    period_us = 1e6 / rate
    for r in rows_:
        assert int(r["periods"]) == int(r["samples"]), r
        p50, p99, worst = (float(r[c]) for c in ("lateness_p50_us", "lateness_p99_us", "lateness_max_us"))
        assert 0 < p50 <= p99 <= worst, r
        assert p50 < period_us, r
        assert abs(float(r["clock_offset_us"])) < 5000, r  # one host, one clock: only the measurement's error
    for i in {r["agent"] for r in rows_}:
        mine = [r for r in rows_ if r["agent"] == i]
        missed, periods = sum(int(r["missed_periods"]) for r in mine), sum(int(r["periods"]) for r in mine)
        assert missed < 0.01 * periods or not keeps_rate, (i, missed, periods)


def exit_of_a_paced_run(code: int, log: str) -> None:
    """0, or 3 when an agent missed more than 1 % of its periods, which it says (the pinned and
    real-time runs share this machine's two cores with the rest: their rate is the first test's)."""
    assert code == 0 or (code == 3 and "missed more than 1 % of their periods" in log), log


def test_a_paced_run_runs_at_its_rate_gives_the_unpaced_numbers_and_reports_its_periods(procs, tmp_path):
    """`dilic run --rate 500` at dt = 1 ms: the rate is not 1/dt (1000), and the trials take
    samples / 500 s of wall time: seen in the trials' starts on the coordinator's log and in
    the agents' samples over time. The numbers are `dilic simulate`'s, fewer than 1 % of the
    periods are missed (exit 0) and the median lateness is under a period (2 ms).
    (--hold 200: no stall of this machine ends a trial here. The agents' loops run under
    SCHED_FIFO where the host allows it, as on a real arm: on this shared 2-core machine,
    under a load of 4-5, 1.4 % of the periods were missed without it, 0.2 % with it.)"""
    args = ["--iterations", "3", "--dt", "0.001", *SHORT]  # 1000-2000 samples a trial: 2-4 s at 500 Hz
    out = tmp_path / "run"
    rt = ["--rt-priority", "10"] if fifo_allowed() else []
    p = procs.start("run", *args, "--rate", "500", "--hold", "200", *rt, "--no-plots", "--out", str(out), name="run")
    wait_until(lambda: endpoint_of(procs.log(p)), 60, "dilic run to print its endpoint")
    with TeamWatch(endpoint_of(procs.log(p))) as watch:
        code = procs.wait(p, 180)
        history = list(watch.history)
    log = procs.log(p)
    assert code == 0, log
    assert "paced at 500 samples per second (period 2 ms, dt 1 ms: 0.5 x the arms' own time)" in log
    assert "Periods of the paced trials" in log and "lateness p50" in log
    text = (out / "metrics.csv").read_text()
    assert text.splitlines()[0].split(",") == list(COLUMNS + TIMING_COLUMNS)
    assert fixed_columns(text) == fixed_columns(simulated_metrics(args, tmp_path / "sim"))
    got = rows(out / "metrics.csv")
    assert_paced(got, 500)
    # wall time: a trial's start to the next one's, less the start's lead, is its samples / 500
    starts = started(log)
    samples = {int(r["iteration"]): int(r["samples"]) for r in got}
    assert sorted(starts) == [1, 2, 3] and all(starts[k][1] == samples[k] for k in starts), (starts, samples)
    for k in (1, 2):
        wall = starts[k + 1][0] - starts[k][0] - START
        assert wall == pytest.approx(samples[k] / 500, rel=0.2), (k, wall, samples[k])
    # and the pace itself, from each agent's status (every 0.5 s) within a trial: 500 samples/s
    for i in (1, 2):
        for k in (1, 2, 3):
            seen = [(t, st.sample) for t, st in history if st.agent == i and st.iteration == k and st.running
                    and 0 < st.sample < samples[k]]
            if len(seen) >= 3:
                (t_a, s_a), (t_b, s_b) = seen[0], seen[-1]
                assert (s_b - s_a) / (t_b - t_a) == pytest.approx(500, rel=0.2), (i, k, seen)
    assert sum(1 for t, st in history if st.running) >= 6, history  # the pace was seen


def fifo_allowed() -> bool:
    """Whether a process here may run under SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:
        return []


def agent_pids(parent: int) -> list[int]:
    """The `dilic agent` processes `dilic run` (``parent``) started."""
    found = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
                cmdline = open(f"/proc/{d}/cmdline", "rb").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == parent and b"\0agent\0" in cmdline:
                found.append(int(d))
    return found


ZENOH_THREAD = re.compile(r"(app|net|acc|tx|rx)-\d+$")  # the names of zenoh's runtime threads


def thread_name(pid: int, tid: int) -> str:
    try:
        return open(f"/proc/{pid}/task/{tid}/comm").read().strip()
    except OSError:
        return ""


def fifo_threads(pid: int) -> dict[int, tuple[int, int, str]]:
    """Each thread of ``pid``: its scheduling policy, priority and name."""
    out = {}
    for tid in threads(pid):
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority, thread_name(pid, tid))
        except OSError:
            pass
    return out


def pinned(pid: int) -> dict[int, tuple[set[int], str]]:
    """Each thread of ``pid``: its CPUs and its name."""
    out = {}
    for tid in threads(pid):
        try:
            out[tid] = (os.sched_getaffinity(tid), thread_name(pid, tid))
        except OSError:
            pass
    return out


def test_cpus_pins_every_thread_of_the_agent(procs):
    """README: `--cpus 1` pins the agent to CPU 1 (here an agent that waits for a coordinator):
    the threads it had before (OpenBLAS's worker, started by numpy's import) and after."""
    a = procs.start("agent", "--id", "1", "--connect", f"tcp/127.0.0.1:{free_port()}", "--cpus", "0",
                    "--join-timeout", "10", name="a")
    wait_until(lambda: any(ZENOH_THREAD.match(name) for _, name in pinned(a.pid).values()), 20,
               "the agent's zenoh session to start")
    threads_ = pinned(a.pid)
    os.kill(a.pid, signal.SIGTERM)
    procs.wait(a, 30)
    assert all(c == {0} for c, _ in threads_.values()), threads_


def test_dilic_run_paced_at_1_over_dt_with_a_real_time_priority(procs, tmp_path):
    """`dilic run --paced` paces at 1/dt (500 Hz at dt = 2 ms) and gives simulate's numbers;
    `--rt-priority 10` runs each agent's loop under SCHED_FIFO where the host allows it, and
    where it does not, each agent says so and runs on."""
    args = ["--iterations", "2", "--dt", "0.002", *SHORT]
    out = tmp_path / "run"
    p = procs.start("run", *args, "--paced", "--rt-priority", "10", "--hold", "200", "--no-plots", "--out", str(out),
                    name="run")
    wait_until(lambda: endpoint_of(procs.log(p)), 60, "dilic run to print its endpoint")
    allowed = fifo_allowed()
    with TeamWatch(endpoint_of(procs.log(p))) as watch:
        watch.wait_at(1, 1, 120)  # both agents running trial 1: their loops are set up
        agents = agent_pids(p.pid)
        fifo = {a: fifo_threads(a) for a in agents}
    code = procs.wait(p, 120)
    log = procs.log(p)
    exit_of_a_paced_run(code, log)
    assert "paced at 500 samples per second (period 2 ms, dt 2 ms: the arms' own time)" in log, log
    assert fixed_columns((out / "metrics.csv").read_text()) == fixed_columns(simulated_metrics(args, tmp_path / "sim"))
    assert_paced(rows(out / "metrics.csv"), 500, keeps_rate=False)
    assert len(agents) == 2, agents
    if allowed:  # the loop's thread (the main one) at priority 10; zenoh's runtime threads keep theirs
        for a, policies in fifo.items():
            assert policies[a][:2] == (os.SCHED_FIFO, 10), (a, policies)
            zenoh = {tid: p for tid, p in policies.items() if ZENOH_THREAD.match(p[2])}
            assert zenoh and all(p[0] != os.SCHED_FIFO for p in zenoh.values()), (a, policies)
        assert "real-time priority" not in log, log
    else:
        assert all(p[0] != os.SCHED_FIFO for policies in fifo.values() for p in policies.values()), fifo
        for i in (1, 2):
            assert f"warning: agent {i}: real-time priority 10:" in log and "CAP_SYS_NICE" in log, log


def test_agents_pinned_to_cpus_with_a_spin_run_a_paced_team_and_a_cpu_it_lacks_is_refused(procs, tmp_path):
    """`dilic agent --cpus 1 --spin-us 300` (agent 1) and `--cpus 0 --spin-us 0` (agent 2)
    under `dilic coordinator --rate 500`: each agent's threads stay on its CPU, the numbers are
    simulate's and the pace holds. `--cpus 99` on a host without CPU 99 is refused with a
    warning that names the CPUs there are, and that agent runs on unpinned."""
    ncpu = os.cpu_count()
    args = ["--iterations", "2", "--dt", "0.002", *SHORT]
    port, *listen = free_ports(3)
    out = tmp_path / "run"
    co = procs.start("coordinator", *args, "--rate", "500", "--hold", "200", "--no-plots",
                     "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), name="co")
    cpus = {1: str(min(1, ncpu - 1)), 2: "0"}
    spin = {1: "300", 2: "0"}
    agents = {i: procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                             "--listen", f"tcp/127.0.0.1:{listen[i - 1]}", "--checkpoint", str(tmp_path / f"a{i}.npz"),
                             "--cpus", cpus[i], "--spin-us", spin[i], name=f"agent{i}") for i in (1, 2)}
    with TeamWatch(f"tcp/127.0.0.1:{port}") as watch:
        watch.wait_at(1, 1, 120)
        affinity = {i: pinned(a.pid) for i, a in agents.items()}
    exit_of_a_paced_run(procs.wait(co, 120), procs.log(co))
    for i, a in agents.items():
        assert procs.wait(a, 30) == 0, procs.log(a)
        # the loop's thread and zenoh's (started with the session, after the CPUs were set)
        mine = {tid: c for tid, (c, name) in affinity[i].items() if tid == a.pid or ZENOH_THREAD.match(name)}
        assert len(mine) > 1 and all(c == {int(cpus[i])} for c in mine.values()), (i, affinity[i])
        assert "warning: agent" not in procs.log(a), procs.log(a)
    assert fixed_columns((out / "metrics.csv").read_text()) == fixed_columns(simulated_metrics(args, tmp_path / "sim"))
    assert_paced(rows(out / "metrics.csv"), 500, keeps_rate=False)
    # a CPU this machine lacks: refused, said, and the agent runs on (here up to its join timeout)
    lone = procs.start("agent", "--id", "1", "--connect", f"tcp/127.0.0.1:{free_port()}", "--cpus", "99",
                       "--join-timeout", "1", name="lone")
    procs.wait(lone, 30)
    said = " ".join(procs.log(lone).split())
    assert f"warning: agent 1: CPU affinity [99]:" in said and f"give CPUs this machine has: 0..{ncpu - 1}" in said, said
    assert "no coordinator of experiment 'paper' answered" in said, said  # it ran on


def paced_pair(procs, tmp_path, iterations: int):
    """The paper's pair paced at 1 kHz with a hold of 30 periods, trials of 3 s, over Zenoh
    on loopback: (the coordinator's process, the agents', the results folder, the coordinator's endpoint)."""
    port, *listen = free_ports(3)  # one draw each could give two of them one port
    out = tmp_path / "run"
    co = procs.start("coordinator", "--iterations", str(iterations), "--dt", "0.001", "--set", "T=3.0",
                     "--set", 'trial_length={kind="fixed"}', "--rate", "1000", "--hold", "30", "--verbose",
                     "--no-plots", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), name="co")
    endpoint = f"tcp/127.0.0.1:{port}"
    agents = [procs.start("agent", "--id", str(i), "--connect", endpoint,
                          "--listen", f"tcp/127.0.0.1:{listen[i - 1]}", "--checkpoint", str(tmp_path / f"a{i}.npz"),
                          name=f"agent{i}") for i in (1, 2)]
    return co, agents, out, endpoint


def test_an_agent_stalled_mid_trial_ends_it_with_deadline_and_the_next_trial_runs(procs, tmp_path):
    """Agent 1 stopped for 50 ms (SIGSTOP, SIGCONT) in trial 2 of a team paced at 1 kHz with a
    hold of 30 periods: agent 2 waits 30 ms for its state, then the trial ends for the team
    (deadline), learning goes on, and trial 3 runs in full."""
    co, agents, out, endpoint = paced_pair(procs, tmp_path, 3)
    with TeamWatch(endpoint) as watch:
        seen = watch.wait_at(2, 1000, 120)  # about 1 s into trial 2
    os.kill(agents[0].pid, signal.SIGSTOP)
    time.sleep(0.05)
    os.kill(agents[0].pid, signal.SIGCONT)
    code = procs.wait(co, 120)
    assert code in (0, 3), procs.log(co)
    status = {}
    for r in rows(out / "metrics.csv"):
        status.setdefault(int(r["iteration"]), set()).add((r["status"], int(r["samples"])))
    assert status[1] == {("complete", 3000)} and status[3] == {("complete", 3000)}, status
    ((text, samples),) = status[2]
    # agent 2's deadline names agent 1; or, where agent 1 woke and found agent 2 stopped
    # before the trial's stop reached it (seen in full test runs, the machine loaded),
    # agent 1's names its own stall: the late one is agent 1 either way
    assert re.fullmatch(r"deadline: (agent 2 had no state from agent 1|agent 1 stalled for \d+ ms at sample \d+ \(its "
                        r"own loop did not run\), then had no state from agent 2) for sample \d+ within 30 periods "
                        r"\(30 ms\)", text), text
    # stopped where agent 1 was stalled: after the samples seen, within a second or so of them
    assert min(st.sample for st in seen.values()) <= samples < 2500, (status, seen)


def test_an_agent_whose_own_stall_passed_the_hold_names_its_stall_not_its_neighbour(procs, tmp_path):
    """The race of the test above, forced: agent 1 is stopped for 50 ms, longer than the
    hold, and agent 2 and the coordinator with it, for 150 ms. Agent 1, woken alone, lacks
    agent 2's state (agent 2 is still stopped, and no stop of the trial can reach it): its
    deadline names its own stall first, where the code before named agent 2 alone (`agent 1
    had no state from agent 2`), and the trial ends there for the team; the next runs in
    full. Agent 2, woken 100 ms later, may say the same of its own stall; on a loaded machine
    it may have waited out the hold on agent 1 between the stops, and named agent 1."""
    co, agents, out, endpoint = paced_pair(procs, tmp_path, 2)
    with TeamWatch(endpoint) as watch:
        watch.wait_at(1, 1000, 120)
    stopped = [agents[0].pid, agents[1].pid, co.pid]  # agent 1 first: a delay between the stops blames agent 1
    try:
        for pid in stopped:
            os.kill(pid, signal.SIGSTOP)
        time.sleep(0.05)
        os.kill(agents[0].pid, signal.SIGCONT)
        time.sleep(0.1)  # agent 1 judges agent 2 once the hold (30 ms) has passed since it came back
    finally:
        for pid in stopped:
            os.kill(pid, signal.SIGCONT)
    code = procs.wait(co, 120)
    assert code in (0, 3), procs.log(co)
    status = {}
    for r in rows(out / "metrics.csv"):
        status.setdefault(int(r["iteration"]), set()).add((r["status"], int(r["samples"])))
    ((text, samples),) = status[1]
    m = re.fullmatch(r"deadline: (agent ([12]) stalled for (\d+) ms at sample \d+ \(its own loop did not run\), then "
                     r"had no state from agent [12]|agent 2 had no state from agent 1) for sample \d+ within 30 periods "
                     r"\(30 ms\)", text)
    assert m, (text, procs.log(co))
    assert m.group(3) is None or 45 <= int(m.group(3)) < 2000, text
    assert 1000 <= samples < 2500 and status[2] == {("complete", 3000)}, status
