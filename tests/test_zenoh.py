"""Integration: real processes over Zenoh on loopback give the in-process numbers."""

from __future__ import annotations

import csv
import os
import time

import pytest

from dilic.protocol import keys

from .conftest import SHORT, cli_overrides, simulated_metrics, trial_files
from .procs import free_port, free_ports, wait_until

pytestmark = pytest.mark.integration



def sim_metrics(args: list[str], tmp_path) -> str:
    return simulated_metrics(args, tmp_path / "sim")


def no_process_left(p):
    try:
        os.killpg(p.pid, 0)
        return False
    except ProcessLookupError:
        return True


TEAMS = {
    "paper": ["--iterations", "3", "--dt", "0.002", "--seed", "7"],
    "ring4": ["--iterations", "2", "--dt", "0.002", *SHORT,
              "--set", "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3]}, {id=4, offset=[0.3, 0.0]}]",
              "--set", "edges=[[1, 2], [2, 3], [3, 4], [4, 1]]"],
    "line5": ["--iterations", "2", "--dt", "0.002", *SHORT,
              "--set", "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3]}, {id=4, offset=[0.3, 0.0]}, {id=5, offset=[0.1, 0.2]}]",
              "--set", "edges=[[1, 2], [2, 3], [3, 4], [4, 5]]", "--set", "leaders=[3]"],
    # every trial ends on a safety stop, decided by the law and the plant: the same sample everywhere
    "ring4-breaching": ["--iterations", "3", "--dt", "0.002", "--seed", "3", "--set", "leaders=[2]",
                        "--set", "edges=[[1, 2], [2, 3], [3, 4], [4, 1]]",
                        "--set", "agents=[{id=1, offset=[0.1, 0.1], arm={m=1.4, I=0.4}}, {id=2, offset=[0.2, 0.2]},"
                                 " {id=3, offset=[0.0, 0.3], arm={m=0.7, l=0.9, lc=0.45}}, {id=4, offset=[0.3, 0.0]}]",
                        "--set", "gains.normalise=false", "--set", "gains.dt_ref=0", "--set", "gains.loop_gain=0", "--set", "gains.revert=false", "--set", "gains.backoff=1", "--set", "gains.P_final=30",
                        "--set", "gains.estimate=false", "--set", "gains.hold_start=false",
                        "--set", "gains.eta_theta=0.1", "--set", "gains.eta_sigma=0.1"],
}


@pytest.mark.parametrize("team", TEAMS)
def test_dilic_run_writes_the_numbers_of_dilic_simulate(team, procs, tmp_path):
    args = TEAMS[team]
    out = tmp_path / "run"
    no_plots = ["--no-plots"] if team == "line5" else []  # run takes simulate's --no-plots too
    p = procs.start("run", *args, *no_plots, "--out", str(out), name="run")
    assert procs.wait(p, 180) == (3 if team == "ring4-breaching" else 0), procs.log(p)
    assert (out / "plots").exists() != bool(no_plots)
    assert (out / "metrics.csv").read_text() == sim_metrics(args, tmp_path)
    assert trial_files(out) == trial_files(tmp_path / "sim")  # trajectories, gamma and profiles, bit for bit
    if team == "ring4-breaching":
        assert "early ends: 3 of 3 trials (safety stop 3)" in procs.log(p)
    # its output is a file, not a terminal: no progress bar, so it logs the team and each trial
    log = procs.log(p)
    assert "agent 1: joined" in log and "trial 1: started" in log, log
    assert "trial 2/" in log and ("trial 2/3: complete" in log or team != "paper"), log
    wait_until(lambda: no_process_left(p), 10, "every agent process to exit")


@pytest.mark.parametrize("team", ["paper", "ring4"])
def test_dilic_run_over_the_low_latency_transport_writes_the_numbers_of_dilic_simulate(team, procs, tmp_path):
    # the low-latency transport does not fragment: the configuration slices and the
    # reports (hundreds of KB) reach the agents and the coordinator only as chunks,
    # and a recording made beside holds the reports whole
    from dilic.agents.results import recording
    from dilic.agents.results import metrics_csv

    args, out = TEAMS[team], tmp_path / "run"
    p = procs.start("run", *args, "--lowlatency", "--no-plots", "--out", str(out),
                    "--record", str(tmp_path / "run.mcap"), name="run")
    assert procs.wait(p, 180) == 0, procs.log(p)
    assert "unixsock-stream/" in procs.log(p) and "(low-latency transport)" in procs.log(p)
    assert (out / "metrics.csv").read_text() == sim_metrics(args, tmp_path)
    assert trial_files(out) == trial_files(tmp_path / "sim")
    assert metrics_csv(recording.recorded_metrics(tmp_path / "run.mcap")) == (out / "metrics.csv").read_text()
    wait_until(lambda: no_process_left(p), 10, "every agent process to exit")


def test_a_stop_at_a_given_sample_gives_the_numbers_of_simulate(procs, tmp_path):
    from dilic.agents import config
    from dilic.agents.services.simulate import simulate

    port, *listen = free_ports(3)
    out = tmp_path / "run"
    args = ["--iterations", "2", "--set", "T=20.0", "--set", 'trial_length={kind="fixed"}']
    co = procs.start("coordinator", *args, "--verbose", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out),
                     name="co")
    for i, own in zip((1, 2), listen):
        procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                    "--listen", f"tcp/127.0.0.1:{own}", name=f"agent{i}")
    wait_until(lambda: "trial 1: started" in procs.log(co), 60, "the first trial to start")
    s = procs.start("stop", "--connect", f"tcp/127.0.0.1:{port}", "--at-sample", "1500", name="stop")
    assert procs.wait(s, 20) == 0, procs.log(s)
    assert "after sample 1500" in procs.log(s)
    assert procs.wait(co, 180) == 0, procs.log(co)
    exp = config.load(None, ["iterations=2", "T=20.0", 'trial_length={kind="fixed"}'])
    simulate(experiment=exp, out=tmp_path / "sim", stop_at=lambda k: 1500 if k == 1 else None)
    assert (out / "metrics.csv").read_text() == (tmp_path / "sim" / "metrics.csv").read_text()
    assert trial_files(out) == trial_files(tmp_path / "sim")
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert {(r["samples"], r["status"]) for r in rows if r["iteration"] == "1"} == {
        ("1500", "stopped: stop requested at sample 1500")}


def test_coordinator_and_agents_started_separately(procs, tmp_path):
    port, *listen = free_ports(3)
    out = tmp_path / "run"
    args = ["--iterations", "2", "--dt", "0.002"]
    co = procs.start("coordinator", *args, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), name="coordinator")
    agents = [procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                          "--listen", f"tcp/127.0.0.1:{own}", name=f"agent{i}") for i, own in zip((1, 2), listen)]
    assert procs.wait(co, 180) == 0, procs.log(co)
    for a in agents:
        assert procs.wait(a, 20) == 0, procs.log(a)
    assert (out / "metrics.csv").read_text() == sim_metrics(args, tmp_path)


def test_agent_reports_a_missing_coordinator(procs):
    a = procs.start("agent", "--id", "1", "--connect", f"tcp/127.0.0.1:{free_port()}", "--join-timeout", "2", name="a")
    assert procs.wait(a, 30) == 1
    assert "no coordinator of experiment 'paper' answered" in procs.log(a)


def test_an_agent_that_cannot_listen_says_so_at_once(procs):
    # its address taken (by a listener, or as another process's connection port):
    # waiting out the join timeout would not free it
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        a = procs.start("agent", "--id", "1", "--listen", f"tcp/127.0.0.1:{port}", "--join-timeout", "60", name="a")
        assert procs.wait(a, 20) != 0
    assert f"cannot listen on tcp/127.0.0.1:{port}: the address is in use" in procs.log(a), procs.log(a)


def test_coordinator_names_the_missing_agents(procs, tmp_path):
    port, other = free_ports(2)
    co = procs.start("coordinator", "--listen", f"tcp/127.0.0.1:{port}", "--join-timeout", "3",
                     "--out", str(tmp_path / "o"), name="co")
    a = procs.start("agent", "--id", "1", "--connect", f"tcp/127.0.0.1:{port}", "--join-timeout", "3", name="a1")
    assert procs.wait(co, 30) == 1
    assert "agents [2] did not join" in procs.log(co).replace("\n", " ")
    procs.wait(a, 30)
    # it gave up before any trial: its folder is gone, and the same --out serves the next try
    assert "nothing was recorded" in procs.log(co) and not (tmp_path / "o").exists()
    again = procs.start("coordinator", "--listen", f"tcp/127.0.0.1:{other}", "--join-timeout", "1",
                        "--out", str(tmp_path / "o"), name="co2")
    assert procs.wait(again, 30) == 1 and "already holds a run" not in procs.log(again)


def test_dilic_stop_ends_the_trial_for_everyone_and_the_next_trial_runs(procs, tmp_path):
    port, *listen = free_ports(3)
    out = tmp_path / "run"
    # full 12 s trials at dt = 1 ms take several seconds each: time to stop one
    co = procs.start("coordinator", "--iterations", "2", "--set", "T=40.0", "--set", 'trial_length={kind="fixed"}',
                     "--verbose", "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out), name="co")
    for i, own in zip((1, 2), listen):
        procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                    "--listen", f"tcp/127.0.0.1:{own}", name=f"agent{i}")

    wait_until(lambda: "trial 1: started" in procs.log(co), 60, "the first trial to start")

    def status_shows_both_running() -> bool:
        st = procs.start("status", "--connect", f"tcp/127.0.0.1:{port}", name=f"status{time.monotonic_ns()}")
        assert procs.wait(st, 30) == 0, procs.log(st)
        table = [line.replace("│", " ").split() for line in procs.log(st).splitlines() if line.startswith("│")]
        # agent, alive, iteration, sample, running, refused (agents report every 0.5 s)
        return "trial 1 of 2" in procs.log(st) and [r[:3] + r[4:] for r in table] == [
            ["1", "yes", "1", "yes", "0"], ["2", "yes", "1", "yes", "0"]]

    wait_until(status_shows_both_running, 20, "dilic status to show both agents running trial 1")
    s = procs.start("stop", "--connect", f"tcp/127.0.0.1:{port}", name="stop")
    assert procs.wait(s, 20) == 0, procs.log(s)
    assert procs.wait(co, 120) == 0, procs.log(co)
    # the coordinator measured it: from its stop to the last agent's report
    (line,) = [ln for ln in procs.log(co).splitlines() if "every agent ended within" in ln]
    assert float(line.split("within ")[1].split(" s")[0]) < 1.0, line
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    first = [r for r in rows if r["iteration"] == "1"]
    assert all(r["status"] == "stopped: stop requested" for r in first), first
    assert all(300 < int(r["samples"]) < 40000 for r in first)
    assert all(r["status"] == "complete" and r["samples"] == "40000" for r in rows if r["iteration"] == "2")


@pytest.mark.parametrize("to_group, sig", [(True, "SIGINT"), (False, "SIGINT"), (False, "SIGTERM")],
                         ids=["ctrl-c-in-a-terminal", "sigint-to-dilic-run-only", "kill-pid-of-dilic-run"])
def test_ctrl_c_on_dilic_run_ends_every_process(procs, tmp_path, to_group, sig):
    import signal

    p = procs.start("run", "--iterations", "50", "--out", str(tmp_path / "run"), name="run")
    wait_until(lambda: (tmp_path / "run" / "metrics.csv").exists(), 120, "the first trial to finish")
    (os.killpg if to_group else os.kill)(p.pid, getattr(signal, sig))
    assert procs.wait(p, 30) == 130, procs.log(p)
    assert "interrupted: trials 1-" in procs.log(p) and "dilic run --resume" in procs.log(p), procs.log(p)
    wait_until(lambda: no_process_left(p), 15, "every agent process to exit")


def test_ctrl_c_on_dilic_run_in_a_trial_then_resume_gives_the_bytes_of_an_uninterrupted_run(procs, tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) while both agents are
    inside trial 2, then `dilic run --resume`: metrics.csv and the trials are simulate's."""
    import json
    import signal

    from dilic.agents.results.folder import trial_file

    from .teamwatch import TeamWatch, endpoint_of

    args = ["--iterations", "3", "--dt", "0.002", "--seed", "7"]
    out = tmp_path / "run"
    p = procs.start("run", *args, "--no-plots", "--verbose", "--out", str(out), name="run")
    wait_until(lambda: endpoint_of(procs.log(p)), 60, "dilic run to print its endpoint")
    with TeamWatch(endpoint_of(procs.log(p))) as watch:
        seen = watch.wait_at(2, 500, 120)
        os.killpg(p.pid, signal.SIGINT)
    assert procs.wait(p, 30) == 130, procs.log(p)
    wait_until(lambda: no_process_left(p), 15, "every agent process to exit")
    log = procs.log(p)
    assert "interrupted: trials 1-1 of 3 are recorded" in log and f"dilic run --resume {out}" in log.replace("\n", ""), log
    # where it landed: inside trial 2 (past its sample 500, before its end was recorded)
    drawn = int(next(ln for ln in log.splitlines() if "trial 2: started" in ln).split(", ")[1].split()[0])
    assert all(st.sample < drawn for st in seen.values()), (seen, drawn)
    assert not trial_file(out, 2).exists()
    assert [json.loads(ln)["record"] for ln in (out / "manifest.jsonl").read_text().splitlines()] == ["run", "trial"]
    again = procs.start("run", "--resume", str(out), "--no-plots", "--verbose", name="again")
    assert procs.wait(again, 180) == 0, procs.log(again)
    assert "trial 1: started" not in procs.log(again) and "trial 2: started" in procs.log(again)
    assert (out / "metrics.csv").read_text() == sim_metrics(args, tmp_path)
    assert trial_files(out) == trial_files(tmp_path / "sim")
    wait_until(lambda: no_process_left(again), 15, "every agent process to exit")


EXAMPLES = ["three_link", "panda", "paper_mujoco"]


@pytest.mark.parametrize("name", EXAMPLES)
def test_dilic_run_of_an_example_writes_the_numbers_of_dilic_simulate(name, procs, tmp_path):
    from pathlib import Path

    from dilic.agents import config
    from dilic.agents.services.simulate import simulate

    path = Path(__file__).parent.parent / "examples" / f"{name}.toml"
    args = ["--iterations", "2", "--set", "T=1.0", "--set", 'trial_length={kind="uniform", low=0.5, high=1.0}']
    p = procs.start("run", str(path), *args, "--no-plots", "--out", str(tmp_path / "run"), name="run")
    assert procs.wait(p, 180) == 0, procs.log(p)
    simulate(experiment=config.load(path, cli_overrides(args)), out=tmp_path / "sim")
    assert (tmp_path / "run" / "metrics.csv").read_text() == (tmp_path / "sim" / "metrics.csv").read_text()
    assert trial_files(tmp_path / "run") == trial_files(tmp_path / "sim")


def test_a_recorded_run_recomputes_its_metrics_from_the_recording(procs, tmp_path):
    from dilic.agents.results import recording
    from dilic.agents.results import metrics_csv

    args = ["--iterations", "2", "--dt", "0.002", *SHORT]
    p = procs.start("run", *args, "--no-plots", "--out", str(tmp_path / "run"), "--record", str(tmp_path / "run.mcap"),
                    name="run")
    assert procs.wait(p, 180) == 0, procs.log(p)
    assert "recorded " in procs.log(p)
    rows = recording.recorded_metrics(tmp_path / "run.mcap")  # the recording alone: it holds the experiment
    assert metrics_csv(rows) == (tmp_path / "run" / "metrics.csv").read_text()


def test_dilic_record_records_a_team_from_a_subscriber_of_its_own(procs, tmp_path):
    from dilic.agents import config
    from dilic.agents.results import recording
    from dilic.agents.results import metrics_csv

    from .conftest import cli_overrides

    port, *listen = free_ports(3)
    args = ["--iterations", "2", "--dt", "0.002", *SHORT]
    co = procs.start("coordinator", *args, "--no-plots", "--listen", f"tcp/127.0.0.1:{port}",
                     "--out", str(tmp_path / "run"), name="coordinator")
    rec = procs.start("record", "--connect", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "team.mcap"),
                      name="record")
    # the recorder's subscriptions are at the coordinator once its query there is answered
    wait_until(lambda: "the coordinator of 'paper' is reached" in procs.log(rec), 30, "the recorder to reach the team")
    agents = [procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                          "--listen", f"tcp/127.0.0.1:{own}", name=f"agent{i}") for i, own in zip((1, 2), listen)]
    assert procs.wait(co, 180) == 0, procs.log(co)
    assert procs.wait(rec, 30) == 0, procs.log(rec)  # it stops at the experiment's end
    for a in agents:
        procs.wait(a, 20)
    exp = config.load(None, cli_overrides(args))
    rows = recording.recorded_metrics(tmp_path / "team.mcap", exp)  # no experiment in it: given here
    assert metrics_csv(rows) == (tmp_path / "run" / "metrics.csv").read_text()


def test_dilic_record_reaches_the_agents_of_a_low_latency_run(procs, tmp_path):
    # the team's processes do not link to others found by gossip (dilic run
    # --lowlatency links them itself), but they tell of them: a recorder given only
    # the coordinator's socket finds every agent and records their states and reports
    import re

    from dilic.agents import config
    from dilic.agents.results import recording
    from dilic.agents.results import metrics_csv

    from .conftest import cli_overrides

    args, out = ["--iterations", "3", "--dt", "0.002", *SHORT], tmp_path / "run"
    run = procs.start("run", *args, "--lowlatency", "--no-plots", "--out", str(out), name="run")
    found = lambda: re.search(r"unixsock-stream/\S+coordinator\.sock", procs.log(run))  # noqa: E731
    wait_until(found, 30, "dilic run to print its endpoint")
    rec = procs.start("record", "--connect", found().group(0), "--out", str(tmp_path / "team.mcap"), name="record")
    assert procs.wait(run, 180) == 0, procs.log(run)
    assert procs.wait(rec, 30) == 0, procs.log(rec)
    _, messages = recording.read(tmp_path / "team.mcap")
    senders = {keys.agent_id(m.key) for m in messages if m.key.endswith("/state")}
    assert senders == {1, 2}, procs.log(rec)
    rows = recording.recorded_metrics(tmp_path / "team.mcap", config.load(None, cli_overrides(args)))
    whole = sorted(k for k in {r["iteration"] for r in rows} if sum(r["iteration"] == k for r in rows) == 2)
    assert whole and whole[-1] == 3  # it subscribed in time for the last trials at least
    lines = (out / "metrics.csv").read_text().splitlines(keepends=True)
    assert metrics_csv([r for r in rows if r["iteration"] in whole]) == "".join(
        [lines[0], *(line for line in lines[1:] if int(line.split(",")[0]) in whole)])


def test_dilic_watch_shows_each_agent_and_its_last_trials_while_the_team_runs(procs, tmp_path):
    port, *listen = free_ports(3)
    ep = f"tcp/127.0.0.1:{port}"
    co = procs.start("coordinator", "--iterations", "6", "--dt", "0.002", "--no-plots", "--listen", ep,
                     "--out", str(tmp_path / "run"), name="coordinator")
    agents = [procs.start("agent", "--id", str(i), "--connect", ep, "--listen", f"tcp/127.0.0.1:{own}",
                          name=f"agent{i}") for i, own in zip((1, 2), listen)]
    live = procs.start("watch", "--connect", ep, "--period", "0.2", name="live")
    wait_until(lambda: (tmp_path / "run" / "metrics.csv").exists(), 120, "the first trial to be recorded")
    once = procs.start("watch", "--once", "--connect", ep, name="once")
    assert procs.wait(once, 30) == 0, procs.log(once)
    view = procs.log(once)
    import re

    assert re.search(r"; trial \d+: complete", view), view  # the last recorded trial (1 or later by now)

    for i in (1, 2):  # a row per agent: alive, its trial and sample
        assert re.search(rf"│\s+{i} │\s+yes │\s+\d+ │\s+\d+ │", view), view
    assert any(c in view for c in "▁▂▃▄▅▆▇█"), view  # the last trials' errors as a curve
    assert procs.wait(co, 180) == 0, procs.log(co)
    assert procs.wait(live, 30) == 0, procs.log(live)  # it ends once the coordinator no longer answers
    assert "no longer answers" in procs.log(live)
    for a in agents:
        procs.wait(a, 20)


def test_a_websocket_client_receives_a_running_teams_states_from_dilic_run_foxglove(procs, tmp_path):
    import asyncio
    import json
    import struct

    websockets = pytest.importorskip("websockets")
    port = free_port()
    # long enough to outlast a slow start under load (the test ends it with Ctrl-C once a state came)
    p = procs.start("run", "--iterations", "300", "--dt", "0.002", "--no-plots", "--out", str(tmp_path / "run"),
                    "--foxglove", str(port), name="run")

    async def client():
        deadline = time.monotonic() + 60
        while True:  # the server starts with the run
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        async with ws:
            channel = None
            while channel is None:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg.get("op") == "advertise":
                    channel = next((c for c in msg["channels"] if c["topic"] == "dilic/paper/agent/2/state"), None)
            subscribe = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel["id"]}]})
            await ws.send(subscribe)
            deadline = time.monotonic() + 30
            while True:
                try:
                    data = await asyncio.wait_for(ws.recv(), 2)
                except (TimeoutError, asyncio.TimeoutError):
                    if time.monotonic() > deadline:
                        raise
                    # twice in full runs the server had not yet taken the channel it had just advertised
                    # ("attempted to subscribe to unknown channel"): a client asks again
                    await ws.send(subscribe)
                    continue
                if isinstance(data, bytes) and data[0] == 1 and struct.unpack_from("<I", data, 1)[0] == 1:
                    return json.loads(data[13:])

    try:
        state = asyncio.run(client())
    except (TimeoutError, asyncio.TimeoutError):  # say where the run was (a rare time-out under load)
        raise AssertionError(f"no state reached the WebSocket client; the run's log:\n{procs.log(p)[-3000:]}") from None
    assert state["kind"] == "state" and state["agent"] == 2 and len(state["q"]) == 2
    assert "Foxglove: open a connection to ws://127.0.0.1:" in procs.log(p)
    p.send_signal(__import__("signal").SIGINT)
    procs.wait(p, 30)


def test_run_team_is_dilic_run_as_a_function(tmp_path):
    """The Python API of `dilic run` (README, "Python API"): launch.run_team writes
    simulate's metrics and trials byte for byte, tells what it started through
    ``say``, calls ``on_trial`` per trial, and leaves no agent process behind."""
    from dilic.agents.services import launch
    from dilic.agents.services.simulate import simulate

    from .conftest import experiment

    exp = experiment("iterations=2", "dt=0.002", "seed=5", "T=2.0", 'trial_length={kind="uniform", low=1.0, high=2.0}')
    said, trials = [], []
    launch.run_team(experiment=exp, out=tmp_path / "run", say=said.append,
                    on_trial=lambda result, rows: trials.append(result.iteration))
    simulate(experiment=exp, out=tmp_path / "sim")
    assert (tmp_path / "run" / "metrics.csv").read_bytes() == (tmp_path / "sim" / "metrics.csv").read_bytes()
    assert trial_files(tmp_path / "run") == trial_files(tmp_path / "sim")
    assert trials == [1, 2]
    assert said[0].startswith("experiment paper: coordinator on tcp/127.0.0.1:") and "2 agent processes" in said[0]
    assert not (tmp_path / "run" / "plots").exists()  # figures are the caller's (plots.render)
    from pathlib import Path

    mine = [p for p in Path("/proc").glob("[0-9]*") if str(tmp_path).encode() in _cmdline(p)]
    assert mine == [], "agent processes left running"


def _cmdline(proc) -> bytes:
    try:
        return (proc / "cmdline").read_bytes()
    except OSError:
        return b""
