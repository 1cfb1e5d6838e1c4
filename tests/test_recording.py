"""Recording the bus to MCAP, and what can be read back from it."""

from __future__ import annotations

import json

import pytest

from dilic.agents.results import recording
from dilic.agents.transport.bus import InMemoryBus, key_matches
from dilic.agents.results import metrics_csv
from dilic.agents.services.simulate import simulate

from .conftest import experiment

mcap = pytest.importorskip("mcap")


def test_key_patterns_match_like_zenohs():
    assert key_matches("dilic/paper/**", "dilic/paper/agent/1/state")
    assert key_matches("dilic/**/state", "dilic/paper/agent/1/state")
    assert key_matches("dilic/paper/**", "dilic/paper")  # ** matches no chunk too
    assert not key_matches("dilic/paper/**", "dilic/other/agent/1/state")
    assert key_matches("dilic/*/agent/*/report", "dilic/paper/agent/3/report")
    assert not key_matches("dilic/*/report", "dilic/paper/agent/3/report")


@pytest.mark.parametrize("engine", ["services", "team"])
def test_a_recording_recomputes_the_runs_metrics_alone(engine, tmp_path):
    exp = experiment("iterations=3", "dt=0.002", "T=2.0", 'trial_length={kind="uniform", low=1.0, high=2.0}')
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "run.mcap", exp.name, bus, experiment=exp)
    simulate(experiment=exp, out=tmp_path / "run", bus=bus, engine=engine, stop_at=lambda k: 300 if k == 2 else None)
    rec.close()
    rows = recording.recorded_metrics(tmp_path / "run.mcap")
    assert metrics_csv(rows) == (tmp_path / "run" / "metrics.csv").read_text()
    assert {r["status"] for r in rows if r["iteration"] == 2} == {"stopped: stop requested at sample 300"}


def recorded_run(tmp_path):
    """One short trial of the paper's pair in the services engine, recorded to run.mcap."""
    exp = experiment("iterations=1", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "run.mcap", exp.name, bus, experiment=exp)
    simulate(experiment=exp, bus=bus, engine="services")
    rec.close()
    return exp, rec


def test_a_recording_opens_as_mcap_with_a_channel_per_key_and_a_schema_per_kind(tmp_path):
    from mcap.reader import make_reader

    exp, rec = recorded_run(tmp_path)
    with open(tmp_path / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics["dilic/paper/agent/1/state"] == "dilic.state"
    assert topics["dilic/paper/agent/2/report"] == "dilic.report"
    assert topics["dilic/paper/trial/end"] == "dilic.trial_end"
    state = json.loads(summary.schemas[next(c.schema_id for c in summary.channels.values()
                                            if c.topic.endswith("1/state"))].data)
    assert state["properties"]["q"] == {"type": "array", "items": {"type": "number"}}
    assert summary.statistics.message_count == rec.messages > 2 * exp.samples  # every state of both agents


def test_a_replay_publishes_the_recorded_messages_in_order(tmp_path):
    exp, rec = recorded_run(tmp_path)
    out = InMemoryBus(log=[])
    n = recording.replay(tmp_path / "run.mcap", out, speed=1e6)
    _, recorded = recording.read(tmp_path / "run.mcap")
    assert n == rec.messages and [k for k, _ in out.log] == [r.key for r in recorded]


def test_a_websocket_client_receives_the_teams_states_from_the_foxglove_server():
    import asyncio
    import struct

    websockets = pytest.importorskip("websockets")
    pytest.importorskip("foxglove")
    from dilic.agents.results.live import FoxgloveServer
    from dilic.protocol.messages import AgentState

    from .procs import free_port

    bus = InMemoryBus()
    server = FoxgloveServer(free_port(), "paper", bus)
    state = lambda s: AgentState(experiment="paper", iteration=1, sample=s, agent=1, q=[0.1, 0.2],  # noqa: E731
                                 qd=[0.0, 0.0], tau_l=[0.0, 0.0], gamma_hat=[0.0, 0.0])
    bus.publish("dilic/paper/agent/1/state", state(0))  # the channel exists once a message came
    bus.poll()

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = {}
            while "dilic/paper/agent/1/state" not in channels:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            ch = channels["dilic/paper/agent/1/state"]
            assert ch["encoding"] == "json" and json.loads(ch["schema"])["title"] == "AgentState"
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
            await asyncio.sleep(0.3)
            for s in (1, 2, 3):
                bus.publish("dilic/paper/agent/1/state", state(s))
                bus.poll()
            got = []
            while len(got) < 3:
                data = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(data, bytes) and data[0] == 1:  # a message data frame
                    sub, _t = struct.unpack_from("<IQ", data, 1)
                    assert sub == 7
                    got.append(json.loads(data[13:]))
            return got

    try:
        got = asyncio.run(client())
    finally:
        server.close()
    assert [m["sample"] for m in got] == [1, 2, 3] and got[0]["q"] == [0.1, 0.2]


def test_a_recorder_waits_for_the_reports_that_arrive_after_the_end(tmp_path):
    # `dilic record` stops at the coordinator's end; over a team's own links the agents'
    # last reports (sent before the end) can arrive after it. They are recorded, and the
    # wait ends once the bus is quiet, not at its limit.
    import time

    exp, _ = recorded_run(tmp_path)
    _, msgs = recording.read(tmp_path / "run.mcap")
    reports = [(r.key, r.message) for r in msgs if r.key.endswith("/report")]
    assert len(reports) == 2

    class LateLinks(InMemoryBus):
        """Delivers one late report per 0.2 s of idling."""

        def __init__(self, late):
            super().__init__()
            self.late, self.next = list(late), time.monotonic() + 0.2

        def idle(self, timeout):
            time.sleep(timeout)
            if self.late and time.monotonic() >= self.next:
                self.publish(*self.late.pop(0))
                self.next = time.monotonic() + 0.2
            self.poll(0.0)

    bus = LateLinks(reports)
    rec = recording.Recorder(tmp_path / "late.mcap", exp.name, bus, experiment=exp)
    start = time.monotonic()
    rec.until_quiet(bus, quiet=0.5, limit=5.0)
    waited = time.monotonic() - start
    rec.close()
    assert rec.messages == 2 and not bus.late
    assert 0.4 + 0.5 <= waited < 2.5  # the last came at about 0.4 s, then 0.5 s of quiet
    rows = recording.recorded_metrics(tmp_path / "late.mcap")
    assert sorted((r["iteration"], r["agent"]) for r in rows) == [(1, 1), (1, 2)]
