"""Integration: trials paced by the wall clock over Zenoh (issue 10)."""

from __future__ import annotations

import csv
import io
import os
import signal
import time

import pytest

from dilic.agents.core.metrics import COLUMNS, TIMING_COLUMNS

from .conftest import SHORT, simulated_metrics
from .procs import free_port, wait_until

pytestmark = pytest.mark.integration



def rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def fixed_columns(text: str) -> list[list[str]]:
    return [[r[c] for c in COLUMNS] for r in csv.DictReader(io.StringIO(text))]


def test_a_paced_run_gives_the_unpaced_numbers_and_reports_its_periods(procs, tmp_path):
    """`dilic run --rate 1000`: every sample at its time, the same numbers as `dilic simulate`,
    and per trial and agent the periods, the missed ones and the lateness, also in the summary.
    (--hold 200: no stall of this machine ends a trial here.)"""
    args = ["--iterations", "2", "--dt", "0.001", *SHORT]
    out = tmp_path / "run"
    p = procs.start("run", *args, "--rate", "1000", "--hold", "200", "--no-plots", "--out", str(out), name="run")
    code = procs.wait(p, 180)
    log = procs.log(p)
    # exit 3 only for a run that missed more than 1 % of an agent's periods, and it says so first
    assert code == 0 or (code == 3 and "missed more than 1 % of their periods" in log), log
    assert "paced at 1000 samples per second (period 1 ms, dt 1 ms: the arms' own time)" in log
    assert "Periods of the paced trials" in log and "lateness p50" in log
    text = (out / "metrics.csv").read_text()
    assert text.splitlines()[0].split(",") == list(COLUMNS + TIMING_COLUMNS)
    assert fixed_columns(text) == fixed_columns(simulated_metrics(args, tmp_path / "sim"))
    for r in rows(out / "metrics.csv"):
        assert int(r["periods"]) == int(r["samples"]) and int(r["missed_periods"]) >= 0
        p50, p99, worst = (float(r[c]) for c in ("lateness_p50_us", "lateness_p99_us", "lateness_max_us"))
        assert 0 < p50 <= p99 <= worst, r
        assert abs(float(r["clock_offset_us"])) < 5000, r  # one host, one clock: only the measurement's error


def test_an_agent_stalled_mid_trial_ends_it_with_deadline_and_the_next_trial_runs(procs, tmp_path):
    """Agent 1 stopped for 50 ms (SIGSTOP, SIGCONT) in trial 2 of a team paced at 1 kHz with a
    hold of 30 periods: agent 2 waits 30 ms for its state, then the trial ends for the team
    (deadline), learning goes on, and trial 3 runs in full."""
    port = free_port()
    out = tmp_path / "run"
    co = procs.start("coordinator", "--iterations", "3", "--dt", "0.001", "--set", "T=3.0",
                     "--set", 'trial_length={kind="fixed"}', "--rate", "1000", "--hold", "30", "--verbose",
                     "--no-plots", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), name="co")
    agents = [procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                          "--listen", f"tcp/127.0.0.1:{free_port()}", "--checkpoint", str(tmp_path / f"a{i}.npz"),
                          name=f"agent{i}") for i in (1, 2)]
    wait_until(lambda: "trial 2: started" in procs.log(co), 120, "trial 2")
    time.sleep(1.0)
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
    assert text.startswith("deadline: agent 2 had no state from agent 1 for sample ") and \
        text.endswith(" within 30 periods (30 ms)"), text
    assert 500 < samples < 2500, status  # stopped where agent 1 was stalled, about 1 s into the trial
