"""The live view (``--foxglove PORT``) as a Foxglove client sees it: either subprotocol,
every channel advertised before the first trial, the recording's schemas and times."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import pytest

from dilic.agents.results import recording
from dilic.agents.services.simulate import simulate
from dilic.agents.transport.bus import InMemoryBus

from .conftest import experiment

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")
pytest.importorskip("mcap")

from dilic.agents.results.live import FoxgloveServer  # noqa: E402 (needs foxglove)


def short_run():
    """The paper's pair, two trials of drawn lengths (S_k < S), 0.5-1 s at dt = 2 ms."""
    return experiment("iterations=2", "dt=0.002", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}')


async def watch(port: int, protocol: str, server: FoxgloveServer, run: threading.Thread, done: list,
                got: dict) -> None:
    """A client connected before the run: subscribes to every channel it is told of,
    starts ``run`` once the server has every subscription, and collects into ``got``
    until the run is over and ``done[0]`` messages came (each wait bounded)."""
    got.update(messages=[], times=[], channels={})
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[protocol], max_size=None) as ws:
        got["protocol"] = ws.subprotocol
        subs = {}
        deadline = time.monotonic() + 10
        while not got["channels"] or len(server.subscriptions) < len(got["channels"]):
            assert time.monotonic() < deadline, "the server never had every subscription"
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except asyncio.TimeoutError:
                continue
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                got["capabilities"] = msg["capabilities"]
            elif msg["op"] == "advertise":
                for c in msg["channels"]:
                    got["channels"][c["topic"]] = c
                    subs[len(subs) + 1] = c["topic"]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sid, "channelId": got["channels"][topic]["id"]} for sid, topic in subs.items()
                    if topic in {c["topic"] for c in msg["channels"]}]}))
        run.start()
        deadline = time.monotonic() + 60
        while not done or len(got["messages"]) < done[0]:
            assert time.monotonic() < deadline, f"{len(got['messages'])} messages of {done}"
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == 1:  # message data: subscription, timestamp, payload
                sid, stamp = struct.unpack_from("<IQ", frame, 1)
                got["messages"].append((subs[sid], stamp, json.loads(frame[13:])))
            elif isinstance(frame, bytes) and frame[0] == 2:  # time: the server's current time
                got["times"].append(struct.unpack_from("<Q", frame, 1)[0])


def recorded(path) -> tuple[dict, list]:
    """A recording's {topic: (schema name, schema)} and its (topic, log time, data) in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {c.topic: (summary.schemas[c.schema_id].name, json.loads(summary.schemas[c.schema_id].data))
                   for c in summary.channels.values()}
        messages = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages(log_time_order=False)]
    return schemas, messages


@pytest.mark.parametrize("protocol", ["foxglove.websocket.v1", "foxglove.sdk.v1"])
def test_a_client_of_either_subprotocol_gets_every_message_as_recorded_from_the_first(protocol, tmp_path):
    """foxglove.websocket.v1 is the ws-protocol specification's (the reference client
    @foxglove/ws-protocol and Lichtblick speak only it), foxglove.sdk.v1 foxglove-sdk's.
    A client connected before the run gets every message the recorder on the same bus
    got, trial 1's start and first states too, with the recording's times (simulated),
    schema names and schemas; the server's current time is the simulated time."""
    exp = short_run()
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "run.mcap", exp.name, bus, experiment=exp)
    server = FoxgloveServer(0, exp.name, bus, experiment=exp)
    done: list[int] = []
    got: dict = {}

    def run():
        simulate(experiment=exp, bus=bus, engine="services")
        done.append(rec.messages)

    try:
        asyncio.run(watch(server.port, protocol, server, threading.Thread(target=run), done, got))
    finally:
        server.close()
        rec.close()
    schemas, messages = recorded(tmp_path / "run.mcap")
    assert got["protocol"] == protocol and "time" in got["capabilities"]
    for topic, (name, schema) in schemas.items():
        assert got["channels"][topic]["schemaName"] == name  # dilic.state, dilic.trial_start, ...
        assert json.loads(got["channels"][topic]["schema"]) == schema
    assert got["messages"][0][0] == "dilic/paper/trial/start" and got["messages"][0][2]["iteration"] == 1
    assert sorted(got["messages"], key=lambda m: m[0]) == sorted(messages, key=lambda m: m[0])  # per topic, in order
    first = next(m for m in got["messages"] if m[0].endswith("/1/state"))
    assert (first[1], first[2]["sample"], first[2]["t"]) == (0, 0, 0.0)
    assert got["times"] == sorted(got["times"]) and got["times"][-1] == max(t for _, t, _ in messages)


def test_without_the_experiment_the_teams_channels_are_made_at_the_start_and_at_an_agents_first_message():
    bus = InMemoryBus()
    server = FoxgloveServer(0, "paper", bus)
    try:
        assert set(server._channels) == {"dilic/paper/trial/start", "dilic/paper/trial/stop",
                                         "dilic/paper/trial/end", "dilic/paper/control/end"}
        from dilic.protocol.messages import Hello

        bus.publish("dilic/paper/agent/3/hello", Hello(experiment="paper", agent=3, heard=[]))
        bus.poll()
        assert {k for k in server._channels if "/agent/3/" in k} == {
            f"dilic/paper/agent/3/{k}" for k in ("hello", "state", "halted", "report", "status")}
    finally:
        server.close()


def test_a_port_in_use_is_refused_with_its_address():
    import socket

    from dilic.agents.errors import DilicError

    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        with pytest.raises(DilicError, match=f"--foxglove {port}: cannot serve on 127.0.0.1:{port}"):
            FoxgloveServer(port, "paper", InMemoryBus())


@pytest.mark.integration
def test_dilic_run_serves_a_client_of_the_specifications_subprotocol_from_trial_1s_start_to_the_end(procs, tmp_path):
    """`dilic run --foxglove PORT` as the reference client @foxglove/ws-protocol meets it
    (it speaks only foxglove.websocket.v1): trial 1's start, every trial's end, the
    experiment's end, and the agents' states, as many as metrics.csv says they ran."""
    import csv

    from .procs import free_port

    port = free_port()
    out = tmp_path / "run"
    args = ["--iterations", "2", "--dt", "0.002", "--set", "T=1.0", "--set",
            'trial_length={kind="uniform", low=0.5, high=1.0}']
    p = procs.start("run", *args, "--no-plots", "--foxglove", str(port), "--out", str(out), name="run")

    async def client() -> dict:
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                                              max_size=None)
                break
            except OSError:
                assert time.monotonic() < deadline and p.poll() is None, procs.log(p)
                await asyncio.sleep(0.05)
        got: dict = {"protocol": ws.subprotocol, "topics": [], "samples": {}}
        subs: dict[int, str] = {}
        async with ws:
            while "dilic/paper/control/end" not in got["topics"]:
                assert time.monotonic() < deadline + 120, procs.log(p)
                frame = await asyncio.wait_for(ws.recv(), 60)
                if isinstance(frame, str) and (msg := json.loads(frame))["op"] == "serverInfo":
                    got["capabilities"] = msg["capabilities"]
                elif isinstance(frame, str) and msg["op"] == "advertise":
                    new = [{"id": len(subs) + n + 1, "channelId": c["id"]} for n, c in enumerate(msg["channels"])]
                    subs.update({s["id"]: c["topic"] for s, c in zip(new, msg["channels"])})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif isinstance(frame, bytes) and frame[0] == 1:
                    topic = subs[struct.unpack_from("<I", frame, 1)[0]]
                    got["topics"].append(topic)
                    data = json.loads(frame[13:])
                    if data["kind"] == "state":
                        got["samples"].setdefault((data["agent"], data["iteration"]), []).append(data["sample"])
        return got

    got = asyncio.run(client())
    assert procs.wait(p, 120) == 0, procs.log(p)
    assert got["protocol"] == "foxglove.websocket.v1"
    topics = got["topics"]
    assert topics.count("dilic/paper/trial/start") == 2 and topics.count("dilic/paper/trial/end") == 2
    assert topics.count("dilic/paper/control/end") == 1
    with open(out / "metrics.csv") as f:
        ran = {(int(r["agent"]), int(r["iteration"])): int(r["samples"]) for r in csv.DictReader(f)}
    assert got["samples"][(1, 2)] == got["samples"][(2, 2)] == list(range(ran[(1, 2)]))
    if "time" in got["capabilities"]:
        # the server knows the experiment (its agents' channels advertised at its start): trial 1's
        # states from sample 0 too. Without it, an agent's channels are made at its first hello,
        # a few hello periods before trial 1, and a slow client may subscribe after it began.
        assert all(got["samples"][key] == list(range(n)) for key, n in ran.items())
