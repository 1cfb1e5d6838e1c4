"""Recording the bus to MCAP, and what can be read back from it."""

from __future__ import annotations

import json

import pytest

from dilic.agents.results import recording
from dilic.agents.transport.bus import InMemoryBus, key_matches
from dilic.agents.results import metrics_csv
from dilic.agents.services.simulate import simulate
from dilic.protocol.messages import Hello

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


def test_a_coordinators_recording_is_on_the_simulated_time_and_replays_at_its_pace(tmp_path):
    """Trial k's sample s at ((k - 1) S + s) dt, each state with its trial time t = s dt,
    the file saying so; a replay plays that time line. A recorder without the
    experiment (a plain `dilic record`) takes dt and S from the first trial start and
    writes the same times; one that sees no trial start keeps the wall clock."""
    import time

    from mcap.reader import make_reader

    exp = experiment("iterations=2", "dt=0.002", "T=1.0", 'trial_length={kind="uniform", low=0.5, high=1.0}')
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "run.mcap", exp.name, bus, experiment=exp)
    plain = recording.Recorder(tmp_path / "plain.mcap", exp.name, bus)
    before = time.time_ns()
    simulate(experiment=exp, bus=bus, engine="services")
    after = time.time_ns()
    rec.close()
    plain.close()
    ns = lambda k, s: round(((k - 1) * exp.samples + s) * exp.dt * 1e9)  # noqa: E731
    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        kinds = set()
        for _, channel, m in reader.iter_messages(log_time_order=False):
            data = json.loads(m.data)
            kinds.add(kind := data["kind"])
            k = data["iteration"]
            expected = {"state": lambda: ns(k, data["sample"]), "trial_start": lambda: ns(k, 0)}.get(
                kind, lambda: ns(k, data["samples"]))()  # an end, a halt, a report: after its last sample
            assert m.log_time == m.publish_time == expected, (channel.topic, data.get("sample"))
            if kind == "state":
                assert data["t"] == data["sample"] * exp.dt
    assert kinds == {"state", "trial_start", "trial_end", "halted", "report"}
    assert meta["dilic.time"] == {"clock": "simulated", "dt": "0.002", "samples": "500"}
    _, msgs = recording.read(tmp_path / "run.mcap")
    times = [r.time_ns for r in msgs]
    span = (times[-1] - times[0]) / 1e9  # from trial 1's start to trial 2's last report
    assert span > 1.0 and times == sorted(times)
    start = time.monotonic()
    recording.replay(tmp_path / "run.mcap", InMemoryBus(), speed=4.0)
    assert span / 4 - 0.01 <= time.monotonic() - start < span / 4 + 1.0
    times_of = lambda path: [(c.topic, m.log_time, m.data) for _, c, m in make_reader(open(path, "rb")).iter_messages(
        log_time_order=False)]  # noqa: E731
    assert times_of(tmp_path / "plain.mcap") == times_of(tmp_path / "run.mcap")  # the same messages, times, JSON
    with open(tmp_path / "plain.mcap", "rb") as f:
        assert {m.name: m.metadata for m in make_reader(f).iter_metadata()} == {"dilic.time": meta["dilic.time"]}
    idle = recording.Recorder(tmp_path / "idle.mcap", exp.name, bus2 := InMemoryBus())
    bus2.publish("dilic/paper/agent/1/hello", Hello(experiment="paper", agent=1, heard=[2]))
    idle.close()
    with open(tmp_path / "idle.mcap", "rb") as f:
        reader = make_reader(f)
        assert {m.name: m.metadata for m in reader.iter_metadata()} == {"dilic.time": {"clock": "wall"}}
        assert all(before <= m.log_time <= time.time_ns() for _, _, m in reader.iter_messages())


def test_a_replay_of_a_resumed_runs_recording_starts_at_its_first_trial(tmp_path):
    """A resumed coordinator records from trial k on, at (k - 1) T: the agents' hellos
    before it go at once, not (k - 1) T earlier."""
    import time

    from dilic.protocol.messages import AgentState, Hello, TrialStart

    exp = experiment("iterations=9", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "resumed.mcap", exp.name, bus, experiment=exp)
    bus.publish("dilic/paper/agent/1/hello", Hello(experiment="paper", agent=1, heard=[2]))
    bus.publish("dilic/paper/trial/start", TrialStart(experiment="paper", iteration=8, nonce=8, samples=500, dt=0.002,
                                                      nominal=500, M_d=[1, 1], C_d=[15.5, 15.5], K_d=[7.5, 7.5],
                                                      P=[10, 10]))
    for s in (0, 50):  # 0.1 s of the trial
        bus.publish("dilic/paper/agent/1/state", AgentState(
            experiment="paper", iteration=8, nonce=8, sample=s, agent=1, q=[0.0, 0.0], qd=[0.0, 0.0], tau_l=[0.0, 0.0],
            gamma_hat=[0.0, 0.0]))
    bus.poll()
    rec.close()
    _, msgs = recording.read(tmp_path / "resumed.mcap")
    assert [r.time_ns for r in msgs] == [0, 7_000_000_000, 7_000_000_000, 7_100_000_000]
    start = time.monotonic()
    assert recording.replay(tmp_path / "resumed.mcap", InMemoryBus()) == 4
    assert 0.1 - 0.01 <= time.monotonic() - start < 1.0  # the trial's 0.1 s, not 7 s before it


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


def test_dilic_replay_publishes_a_recording_to_a_subscriber_on_its_recorded_time_line(procs, tmp_path):
    """`dilic replay FILE --speed 2` (issue 27 item 11: the command, not only the library):
    a Zenoh subscriber of the test's own receives every recorded message of the trials, in
    order, each about (its recorded time - the first trial start's) / 2 after that start."""
    import threading
    import time

    from dilic.agents.transport.zenoh_bus import ZenohBus, session_config

    from .procs import free_port, wait_until

    exp = experiment("iterations=2", "dt=0.002", "T=1.0", 'trial_length={kind="fixed"}')
    bus = InMemoryBus()
    rec = recording.Recorder(tmp_path / "run.mcap", exp.name, bus, experiment=exp)
    simulate(experiment=exp, bus=bus, engine="services")
    rec.close()
    msgs = list(recording.read(tmp_path / "run.mcap")[1])
    trial = [(r.key, r.time_ns) for r in msgs if getattr(r.message, "iteration", 0) >= 1]  # from trial 1's start
    span = (trial[-1][1] - trial[0][1]) / 1e9
    assert span > 1.9  # two trials of 1 s of simulated time
    port, got, lock = free_port(), [], threading.Lock()

    def on_message(key, msg):
        with lock:
            got.append((key, time.monotonic()))

    with ZenohBus(session_config(listen=[f"tcp/127.0.0.1:{port}"]), delivery="direct") as sub:  # timed on arrival
        sub.subscribe(f"dilic/{exp.name}/**", on_message)
        p = procs.start("replay", str(tmp_path / "run.mcap"), "--speed", "2", "--connect", f"tcp/127.0.0.1:{port}",
                        name="replay")
        assert procs.wait(p, 60) == 0, procs.log(p)
        assert f"replayed {len(msgs)} messages" in procs.log(p)
        wait_until(lambda: sum("hello" not in k for k, _ in list(got)) >= len(trial), 10, "the replayed messages")
    with lock:
        arrived = [(k, t) for k, t in got if "hello" not in k]
    assert [k for k, _ in arrived] == [k for k, _ in trial]  # every one, in the recorded order
    first = arrived[0][1]
    for (key, sent), (_, at) in zip(trial, arrived):
        due = (sent - trial[0][1]) / 1e9 / 2
        assert due - 0.05 <= at - first <= due + 0.25, (key, due, at - first)
