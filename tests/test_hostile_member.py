"""Issue 23, items 3-5, on real processes over Zenoh: what a member (or anyone on an
open team's network) sends cannot crash the coordinator or an agent, cannot make them
hold memory, and cannot blame another agent. The messages go from a session of the
test's own, on the real keys, while the team runs."""

from __future__ import annotations

import csv
import re

import msgpack
import pytest
import zenoh

from dilic.protocol import keys
from dilic.protocol.codec import CHUNK, chunks, encode
from dilic.protocol.messages import PROTOCOL_VERSION, Ending, Halted, Hello

from .conftest import simulated_metrics
from .procs import free_ports, wait_until
from .teamwatch import TeamWatch

pytestmark = pytest.mark.integration

RELIABLE = {"congestion_control": zenoh.CongestionControl.BLOCK, "reliability": zenoh.Reliability.RELIABLE}
LONG = ["--iterations", "2", "--dt", "0.002", "--set", 'trial_length={kind="fixed"}']  # 6000 samples a trial


def team(procs, tmp_path, args) -> tuple:
    """The coordinator, a watch of the test's own that the coordinator routes to (it sees
    every trial start), then the agents."""
    port, *listen = free_ports(3)
    co = procs.start("coordinator", *args, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "run"),
                     "--verbose", name="co")
    watch = TeamWatch(f"tcp/127.0.0.1:{port}")
    try:
        watch.wait_routed(60)
    except BaseException:
        watch.close()
        raise
    for i, own in zip((1, 2), listen):
        procs.start("agent", "--id", str(i), "--connect", f"tcp/127.0.0.1:{port}",
                    "--listen", f"tcp/127.0.0.1:{own}", "--checkpoint", str(tmp_path / f"agent-{i}.npz"),
                    name=f"agent{i}")
    return co, watch


def statuses(out):
    with open(out / "metrics.csv") as f:
        return {int(r["iteration"]): r["status"] for r in csv.DictReader(f)}


def test_oversized_and_malformed_messages_are_refused_undecoded_and_change_no_number(procs, tmp_path):
    co, watch = team(procs, tmp_path, LONG)
    with watch:
        wait_until(lambda: "trial 1: started" in procs.log(co), 120, "trial 1")
        session = watch.bus.session
        # 1. a status query carrying 200 KiB (a status query carries nothing): no answer
        big_status = msgpack.packb({"v": PROTOCOL_VERSION, "kind": "stop_request", "experiment": "paper",
                                    "reason": "x" * (200 * 1024)})
        replies = [r for r in session.get(keys.team_status("paper"), payload=big_status, timeout=2.0) if r.ok]
        # and the same query with none is answered: the coordinator is alive and serving
        answered = [r for r in session.get(keys.team_status("paper"), timeout=2.0) if r.ok]
        # 2. a hello of 2.5 MB, in chunks, on agent 1's hello key: agent 2 refuses each part undecoded
        hello = encode(Hello(experiment="paper", agent=1, heard=list(range(1, 512 * 1024))))
        pub = session.declare_publisher(keys.agent_hello("paper", 1), **RELIABLE)
        for part in chunks(hello, 7):
            pub.put(part)
        # 3. on agent 1's report key, a chunked message of 10**6 parts (refused at its first
        # part) and one of 3 parts that never ends (held, then dropped after its timeout)
        rep = session.declare_publisher(keys.agent_report("paper", 1), **RELIABLE)
        head = {"v": PROTOCOL_VERSION, "kind": "chunk", "id": 9, "index": 0, "data": b"\0" * CHUNK}
        rep.put(msgpack.packb({**head, "count": 10 ** 6}))
        rep.put(msgpack.packb({**head, "id": 10, "count": 3}))
        # 4. a report whose theta has the shape [2**32, 2**32] and no bytes (numpy's product is 0)
        shaped = {"v": PROTOCOL_VERSION, "kind": "report", "experiment": "paper", "iteration": 1, "agent": 1,
                  "samples": 0, "status": {"kind": "complete", "detail": "", "agent": None, "sample": None},
                  "base": 0, **{f: [[0, 2], b""] for f in ("q", "qd", "tau_l", "tau", "delta", "sigma", "r")},
                  "alpha": [[0], b""], "theta": [[2 ** 32, 2 ** 32], b""]}
        rep.put(msgpack.packb(shaped))
        # 5. a state of 2 KiB on agent 1's state key (a state of this arm is under 200 bytes)
        state = session.declare_publisher(keys.agent_state("paper", 1), **RELIABLE)
        state.put(msgpack.packb({"v": PROTOCOL_VERSION, "kind": "state", "experiment": "paper", "iteration": 1,
                                 "sample": 200, "agent": 1, "q": [0.0] * 64, "qd": [0.0] * 64,
                                 "tau_l": [0.0] * 64, "gamma_hat": [0.0] * 64}))
        for p in (pub, rep, state):
            p.undeclare()
    assert replies == [] and len(answered) == 1
    assert procs.wait(co, 240) == 0, procs.log(co)
    logs = {name: procs.log(p) for name, p in (("co", co), *((f"agent{i}", a) for i, a in
                                                            enumerate(procs.started("agent"), 1)))}
    for name, text in logs.items():
        assert "Traceback" not in text, (name, text)
    co_log, agent2 = logs["co"], logs["agent2"]
    assert "a payload on a team_status query, which carries none (refused undecoded)" in co_log, co_log
    assert re.search(r"agent/1/report: a chunked message larger than the \d+ bytes taken on its key: refused at its "
                     "first part", co_log), co_log
    assert "field theta: 0 bytes do not fill shape [4294967296, 4294967296]" in co_log, co_log
    assert co_log.count("refused a message on dilic/paper/agent/1/report: field theta") == 1
    assert "a hello payload of more than 16384 bytes (refused undecoded)" in agent2, agent2
    assert "a state payload of more than" in agent2, agent2
    assert re.search(r"refused \d+ messages: ", co_log), co_log  # the coordinator's totals, at the end
    assert (tmp_path / "run" / "metrics.csv").read_text() == simulated_metrics(LONG, tmp_path / "sim")


def test_a_halt_that_blames_another_agent_names_its_sender(procs, tmp_path):
    """The probe's attack: a halt on agent 2's key whose cause is a safety stop of agent 1
    (agent 1's log shows no breach). The trial ends there (agent 2 said it stopped), but
    its record names agent 2, the sender, not agent 1; the next trial runs in full."""
    co, watch = team(procs, tmp_path, LONG)
    with watch:
        watch.wait_at(1, 10, 120)
        # agent 2's credential reads the trial start: its nonce is known to it
        lie = Halted(experiment="paper", iteration=1, nonce=watch.nonce(1), agent=2, samples=5500, heard=[[1, 5500]], cause=Ending(
            kind="safety stop", detail="agent 1, |q2'| = 10.42 rad/s above 10 at sample 5500", agent=1, sample=5500))
        session = watch.bus.session
        session.put(keys.agent_halted("paper", 2), encode(lie), congestion_control=zenoh.CongestionControl.BLOCK)
        code = procs.wait(co, 240)
    status = statuses(tmp_path / "run")
    assert status[2] == "complete", status
    assert status[1] == "error: agent 2 halted at sample 5500 giving a cause that does not name it (refused)", status
    assert "agent 1" not in status[1]
    assert "refused a message (a halt whose cause does not name its sender)" in procs.log(co)
    # no trial failed on the law's account, but one of two ended as an error: the exit says so
    assert code == 3, procs.log(co)
    assert "1 of 2 trials (50 %) ended as errors of an agent's code or robot, the first at k = 1" in procs.log(co)
