"""Faults on real processes: a killed agent, junk on the real keys, a duplicate id."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dilic.agents.results import read

from dilic.agents.results.folder import trial_file

from .conftest import simulated_metrics, trial_files
from .procs import free_ports, wait_until
from .teamwatch import TeamWatch, endpoint_of

pytestmark = pytest.mark.integration


def team(procs, tmp_path, args, *, agents=(1, 2), verbose=False):
    port, *listen = free_ports(1 + len(agents))
    out = tmp_path / "run"
    co = procs.start("coordinator", *args, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), "--verbose",
                     name="co")
    eps = {i: f"tcp/127.0.0.1:{p}" for i, p in zip(agents, listen)}

    def agent(i, name=None):
        extra = ["--verbose"] if verbose else []
        return procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}", "--listen", eps[i],
                           "--checkpoint", str(tmp_path / f"agent-{i}.npz"), *extra, name=name or f"agent{i}")

    return co, out, port, eps, agent


def test_junk_on_the_real_keys_changes_no_number(procs, tmp_path):
    args = ["--iterations", "3", "--dt", "0.002", "--set", "T=4.0",
            "--set", 'trial_length={kind="uniform", low=2.0, high=4.0}']
    co, out, port, eps, agent = team(procs, tmp_path, args)
    agents = [agent(1), agent(2)]
    junk = subprocess.Popen([sys.executable, str(Path(__file__).parent / "junk.py"),
                             ",".join([f"tcp/127.0.0.1:{port}", *eps.values()]), "paper"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert procs.wait(co, 240) == 0, procs.log(co)
    finally:
        sent, _ = junk.communicate(timeout=30)
    assert "bad messages" in sent and int(sent.split()[1]) > 1000, sent
    for a in agents:
        assert procs.wait(a, 30) == 0, procs.log(a)
    assert (out / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
    logs = procs.log(agents[1])
    for reason in ("not msgpack", "empty payload", "protocol version 99", "unknown kind 'teleport'", "non-finite"):
        assert reason in logs, reason


def rows(out):
    return list(csv.DictReader(open(out / "metrics.csv")))


def test_a_killed_agent_ends_the_trial_early_and_rejoins_from_its_checkpoint(procs, tmp_path):
    args = ["--iterations", "4", "--set", 'trial_length={kind="fixed"}']
    co, out, port, eps, agent = team(procs, tmp_path, args, verbose=True)
    agent(1)
    victim = agent(2)
    with TeamWatch(f"tcp/127.0.0.1:{port}") as watch:
        seen = watch.wait_at(2, 500, 120)  # into the trial: both agents past its sample 500
        os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    wait_until(lambda: "agent 2: gone (its process ended" in procs.log(co), 5, "the coordinator to notice")
    # the team's trial 2 ended and was recorded before the agent comes back
    wait_until(lambda: "trial 2/4: lost" in procs.log(co), 30, "trial 2 to be recorded as lost")
    again = agent(2, name="agent2-again")  # the same command again
    assert procs.wait(co, 240) == 0, procs.log(co)
    assert procs.wait(again, 30) == 0, procs.log(again)
    got = rows(out)
    assert [(r["iteration"], r["agent"]) for r in got] == [(str(k), str(i)) for k in range(1, 5) for i in (1, 2)]
    cut = {r["agent"]: r for r in got if r["iteration"] == "2"}
    # one end for the team, at the last sample both completed, named after the lost agent
    assert cut["1"]["status"] == cut["2"]["status"], cut
    assert cut["2"]["status"].startswith(("lost: agent 2, process ended or unreachable", "lost: agent 2, seen gone")), cut
    assert cut["1"]["samples"] == cut["2"]["samples"] and 0 < int(cut["2"]["samples"]) < 12000, cut
    assert int(cut["2"]["samples"]) >= min(st.sample for st in seen.values()), (cut, seen)  # killed after that
    # agent 1 kept its learning up to there only: beyond it, its profiles are those of trial 1
    S_k = int(cut["1"]["samples"])
    t1, t2 = read(out).trial(1), read(out).trial(2)
    for name in ("alpha", "theta", "sigma", "r"):
        np.testing.assert_array_equal(t2[f"agent1/{name}"][S_k:], t1[f"agent1/{name}"][S_k:])
    assert t2["agent1/q"].shape == (S_k, 2)
    assert all(r["status"] == "complete" and r["samples"] == "12000" for r in got if r["iteration"] != "2")
    # noticed at once, and the restarted agent went on from its own checkpoint of trial 1
    (line,) = [ln for ln in procs.log(co).splitlines() if "every agent ended within" in ln]
    assert float(line.split("within ")[1].split(" s")[0]) < 1.0, line
    assert "resumed its profiles after trial 1" in procs.log(again)


def test_a_second_process_with_a_live_id_is_refused(procs, tmp_path):
    args = ["--iterations", "2", "--set", 'trial_length={kind="fixed"}']
    co, out, port, eps, agent = team(procs, tmp_path, args)
    agent(1)
    agent(2)
    wait_until(lambda: "trial 1: started" in procs.log(co), 120, "trial 1 to start")
    twin = procs.start("agent", "--id", "2", "--connect", f"tcp/127.0.0.1:{port}", name="twin")
    assert procs.wait(twin, 30) == 1
    assert "agent 2 of experiment 'paper' is already running" in procs.log(twin).replace("\n", " ")
    assert procs.wait(co, 240) == 0, procs.log(co)
    assert all(r["status"] == "complete" for r in rows(out))


def test_a_killed_coordinator_resumed_from_its_folder_finishes_with_the_numbers_of_a_clean_run(procs, tmp_path):
    # Random trial lengths: the resumed run must draw the same T_k as a clean one.
    args = ["--iterations", "3"]
    co, out, port, eps, agent = team(procs, tmp_path, args, verbose=True)
    agents = [agent(1), agent(2)]
    with TeamWatch(f"tcp/127.0.0.1:{port}") as watch:
        watch.wait_at(2, 200, 120)  # both agents into trial 2
        os.killpg(co.pid, signal.SIGKILL)
    co.wait()
    for a in agents:
        wait_until(lambda: "the coordinator is gone; trial 2 ends here" in procs.log(a), 5, "the agents to notice")
        assert a.poll() is None  # still there, waiting for a coordinator
    import numpy as np

    def checkpointed(i: int) -> int:
        with np.load(tmp_path / f"agent-{i}.npz") as z:
            return int(z["iteration"])

    for i in (1, 2):  # the interrupted trial's learning is kept (written just after the log line)
        wait_until(lambda: checkpointed(i) == 2, 5, f"agent {i}'s checkpoint of trial 2")
    assert [r["iteration"] for r in rows(out)] == ["1", "1"]  # trial 2 was never recorded

    co2 = procs.start("coordinator", "--resume", str(out), "--listen", f"tcp/127.0.0.1:{port}", "--verbose",
                      name="co2")
    assert procs.wait(co2, 240) == 0, procs.log(co2)
    log = procs.log(co2)
    assert "trial 1: started" not in log and "trial 2: started" in log  # the finished trial is not redone
    for a in agents:
        assert procs.wait(a, 30) == 0, procs.log(a)
        assert "trial 2 runs again" in procs.log(a)
    # The unrecorded trial ran again from the profiles before it: every number as in a clean run.
    assert (out / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
    records = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert [r["record"] for r in records] == ["run", "trial", "resume", "trial", "trial"]
    assert records[2]["next"] == 2
    for i in (1, 2):  # the resumed run is the same run: the agents' checkpoints are of it
        with np.load(tmp_path / f"agent-{i}.npz") as z:
            assert str(z["run"]) == records[0]["run"] and int(z["iteration"]) == 3


def test_resume_refuses_a_folder_that_is_not_a_run_and_extra_options(procs, tmp_path):
    (tmp_path / "empty").mkdir()
    p = procs.start("coordinator", "--resume", str(tmp_path / "empty"), name="bad")
    assert procs.wait(p, 30) == 2
    assert "no config.toml and manifest.jsonl here" in procs.log(p).replace("\n", " ")
    p = procs.start("coordinator", "--resume", str(tmp_path), "--iterations", "5", name="extra")
    assert procs.wait(p, 30) == 2
    assert "drop --iterations" in procs.log(p)


def test_dilic_run_killed_outright_resumes_from_its_folder_to_the_numbers_of_a_clean_run(procs, tmp_path):
    # The coordinator and every agent die at once (a power cut): the folder and the
    # agents' checkpoints in it are all that is left.
    args = ["--iterations", "3", "--dt", "0.002"]
    out = tmp_path / "run"
    run = procs.start("run", *args, "--out", str(out), "--verbose", name="run")
    wait_until(lambda: endpoint_of(procs.log(run)), 60, "dilic run to print its endpoint")
    with TeamWatch(endpoint_of(procs.log(run))) as watch:
        seen = watch.wait_at(2, 500, 120)  # both agents 500 samples or more into trial 2
        os.killpg(run.pid, signal.SIGKILL)
    run.wait()
    # where it landed: inside trial 2 (its sample 500 passed, its end not recorded)
    drawn = int(next(ln for ln in procs.log(run).splitlines() if "trial 2: started" in ln).split(", ")[1].split()[0])
    assert all(st.sample < drawn for st in seen.values()), (seen, drawn)
    assert [r["iteration"] for r in rows(out)] == ["1", "1"]
    assert not trial_file(out, 2).exists()
    records = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert [r["record"] for r in records] == ["run", "trial"]
    again = procs.start("run", "--resume", str(out), "--verbose", name="again")
    assert procs.wait(again, 240) == 0, procs.log(again)
    log = procs.log(again)
    assert "trial 1: started" not in log and "trial 2: started" in log  # the unrecorded trial runs again
    assert (out / "metrics.csv").read_text() == simulated_metrics(args, tmp_path / "sim")
    assert trial_files(out) == trial_files(tmp_path / "sim")


def children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_agents_of_a_dilic_run_killed_with_sigkill_end_with_it(procs, tmp_path):
    # SIGKILL (or the OOM killer) ends `dilic run` with no chance to end its agents:
    # they end themselves, cleanly, instead of waiting for a coordinator that is gone.
    run = procs.start("run", "--iterations", "50", "--dt", "0.002", "--out", str(tmp_path / "run"),
                      "--verbose", name="run")
    wait_until(lambda: "trial 1: started" in procs.log(run), 120, "trial 1 to start")
    agents = children(run.pid)
    assert len(agents) == 2 and all(alive(a) for a in agents), agents
    run.send_signal(signal.SIGKILL)  # the run alone, not its process group
    run.wait()
    wait_until(lambda: not any(alive(a) for a in agents), 15, "the agents of the killed run to end")


def test_status_stop_and_watch_find_the_team_running_on_this_host_with_no_endpoint(procs, tmp_path):
    # `dilic run` says where it listens in the user's state folder; the operator's
    # commands, given no --connect and no --experiment, ask that team (here named "mine")
    run = procs.start("run", "--iterations", "50", "--dt", "0.002", "--set", 'name="mine"', "--out",
                      str(tmp_path / "run"), "--verbose", name="run")
    wait_until(lambda: "trial 1: started" in procs.log(run), 120, "trial 1 to start")
    st = procs.start("status", name="status")
    assert procs.wait(st, 60) == 0, procs.log(st)
    assert "dilic/mine: trial" in procs.log(st), procs.log(st)
    w = procs.start("watch", "--once", name="watch")
    assert procs.wait(w, 60) == 0 and "dilic/mine: trial" in procs.log(w), procs.log(w)
    sp = procs.start("stop", name="stop")
    assert procs.wait(sp, 60) == 0 and "the coordinator of 'mine' ends the running trial now" in procs.log(sp)
    wait_until(lambda: "stop requested" in procs.log(run), 30, "the run to take the stop")
    run.send_signal(signal.SIGINT)
    assert procs.wait(run, 60) == 130
    assert not list((tmp_path / "state" / "dilic" / "local-teams").glob("*.json"))  # gone with the run
    # no team here: the error says how to reach one elsewhere
    st = procs.start("status", "--timeout", "1", name="none")
    assert procs.wait(st, 60) == 1
    assert "--connect tcp/HOST:7447" in " ".join(procs.log(st).split()), procs.log(st)
