"""A member cannot crash the coordinator or an agent (issue 23, item 3): a property-based
fuzzer drives every handler of both with valid-looking and malformed messages, through
the codec as the transports do. Whatever the bytes, decoding raises only ProtocolError,
no exception escapes a handler, and the coordinator's metrics of a trial can always be
computed from what it accepted."""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
from unittest import mock

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from dilic.agents.core import ends
from dilic.agents.errors import ProtocolError
from dilic.agents.services.node import CoordinatorNode, Handshake
from dilic.agents.services.service import AgentService, fetch_config
from dilic.agents.services.simulate import simulate
from dilic.agents.transport.bus import InMemoryBus
from dilic.protocol import keys
from dilic.protocol.codec import decode, encode
from dilic.protocol.messages import (
    PROTOCOL_VERSION, AgentReport, ClockReading, Halted, Hello, Status, StopRequest, TeamStatus, TrialEnd, TrialStart,
)

from .conftest import experiment

# the same examples on every run (a suite that passes passes again), and no example
# database written into the tree (for a longer search, raise max_examples)
FIXED = {"derandomize": True, "database": None}
set_hypothesis_home_dir(os.path.join(tempfile.gettempdir(), "dilic-hypothesis"))  # its caches: not in the tree
EXP = experiment("iterations=3", "dt=0.002", 'trial_length={kind="fixed", length=0.1}')  # 50 samples a trial
NAME = EXP.name


def _recorded() -> dict[str, list]:
    """Real messages of each kind, as a services run of EXP sends them."""
    log: list = []
    simulate(experiment=EXP, bus=InMemoryBus(log=log), engine="services")
    by_kind: dict[str, list] = {}
    for key, m in log:
        by_kind.setdefault(m.kind, []).append((key, m))
    return by_kind


REAL = _recorded()
# Every world's trial start draws this nonce, and the templates and reports carry it: what the
# fuzzer sends is of the running trial unless it changes the nonce, so it reaches the handlers'
# later checks (a message of another start is refused at the first)
NONCE = 12345
# a template per kind: its wire map (the fuzzer changes its fields)
TEMPLATES = {kind: msgpack.unpackb(encode(ms[-1][1])) for kind, ms in REAL.items()}
for t in TEMPLATES.values():
    if "nonce" in t:
        t["nonce"] = NONCE
for extra in (Hello(experiment=NAME, agent=1, heard=[2]), StopRequest(experiment=NAME, reason="x", at_sample=10),
              Status(experiment=NAME, agent=2, iteration=1, sample=3, running=True, refused=0),
              ClockReading(experiment=NAME), TeamStatus(experiment=NAME, iteration=1, iterations=3, alive=[1],
                                                        agents=[])):
    TEMPLATES[extra.kind] = msgpack.unpackb(encode(extra))
TEMPLATES["chunk"] = {"v": PROTOCOL_VERSION, "kind": "chunk", "id": 1, "index": 0, "count": 2, "data": b"x"}

# every key a member or an operator can put or ask on, for either agent
TOPICS = [keys.agent_state(NAME, i) for i in (1, 2)] + [keys.agent_halted(NAME, i) for i in (1, 2)] \
    + [keys.agent_report(NAME, i) for i in (1, 2)] + [keys.agent_status(NAME, i) for i in (1, 2)] \
    + [keys.agent_hello(NAME, i) for i in (1, 2)] \
    + [keys.trial_start(NAME), keys.trial_stop(NAME), keys.trial_end(NAME), keys.end(NAME)]
QUERIES = [keys.stop_request(NAME), keys.team_status(NAME), keys.clock(NAME), keys.agent_config(NAME, 1)]

# The malformed arrays of the issue: shapes that overflow, are not lengths, or have no dimension
# (2**70 is past msgpack's integers: it comes as a float)
BAD_SHAPES = [[[2 ** 32, 2 ** 32], b""], [[], b"\x00" * 8], [[2.0 ** 70], b""], [[True], b"\x00" * 8],
              [[True, 2], b"\x00" * 16], [[-1, 2], b""], [[2 ** 64 - 1, 0], b""], [[0, 2 ** 63], b""], [[1, 1, 1], b"\x00" * 8]]

leaves = (st.none() | st.booleans() | st.integers(min_value=-2 ** 63, max_value=2 ** 64 - 1)
          | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20) | st.binary(max_size=40))
values = st.recursive(leaves, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


@st.composite
def wire_maps(draw) -> dict:
    """A message of a real kind, as a map, with some of its fields changed, removed or added."""
    kind = draw(st.sampled_from(sorted(TEMPLATES)))
    data = dict(TEMPLATES[kind])
    for _ in range(draw(st.integers(0, 3))):
        field = draw(st.sampled_from(sorted(data) + ["extra"]))
        action = draw(st.sampled_from(["value", "drop", "shape", "nudge"]))
        if action == "drop":
            data.pop(field, None)
        elif action == "shape":
            data[field] = draw(st.sampled_from(BAD_SHAPES))
        elif action == "nudge" and isinstance(data.get(field), int) and not isinstance(data[field], bool):
            data[field] += draw(st.sampled_from([-1, 1, 2 ** 31, -2 ** 31]))
        elif action == "nudge" and isinstance(data.get(field), list) and len(data[field]) == 2 \
                and isinstance(data[field][0], list) and isinstance(data[field][1], bytes) \
                and data[field][0] and all(type(d) is int and 0 <= d < 10 ** 5 for d in data[field][0]):
            shape, raw = data[field]  # an array of one row more or less, its bytes to match
            rows = max(0, shape[0] + draw(st.sampled_from([-1, 1])))
            cols = shape[1] if len(shape) > 1 else 1
            data[field] = [[rows, *shape[1:]], b"\x00" * (8 * rows * cols)]
        else:
            data[field] = draw(values)
    return data


payloads = wire_maps().map(lambda d: msgpack.packb(d, use_bin_type=True)) \
    | values.map(lambda v: msgpack.packb(v, use_bin_type=True)) | st.binary(max_size=64)


def decoded(payload: bytes):
    """The message a transport would hand on, or None for one it refuses: decode may
    raise nothing but ProtocolError."""
    try:
        return decode(payload)
    except ProtocolError:
        return None


@dataclasses.dataclass
class World:
    bus: InMemoryBus
    node: CoordinatorNode
    agents: list[AgentService]

    def deliver(self, key: str, msg) -> None:
        self.bus.publish(key, msg)
        self.bus.poll()

    def settle(self) -> None:
        """What the coordinator's loop does with it: a complete trial's metrics computed."""
        co = self.node.co
        if co.complete():
            co.result()


def world(phase: str) -> World:
    """A coordinator and both agents on one in-memory bus, in ``phase``: before any trial,
    running trial 1 (the agents wait for a neighbour that never steps: agent 2's states are
    held back), or after trial 1's end with agent 2's report in."""
    bus = InMemoryBus()
    node = CoordinatorNode(experiment=EXP, bus=bus)
    agents = [AgentService(config=fetch_config(bus, NAME, i, 0.0), bus=bus) for i in (1, 2)]
    for svc in agents:
        Handshake(svc, bus)
    bus.poll()
    w = World(bus, node, agents)
    if phase != "idle":
        with mock.patch("dilic.agents.services.coordinator.secrets.randbits", return_value=NONCE):
            start = node.co.start(1)
        if phase == "running":
            agents[1].runner.advance = lambda: None  # agent 2 holds its trial at sample 0
        bus.poll()
        if phase == "ended":
            # trial 1 ran through in memory: drop agent 1's report, keep agent 2's
            assert node.co._end is not None and start.iteration == 1
            node.co._reports.pop(1, None)
    return w


def _quiet(caplog):
    caplog.set_level(logging.ERROR)


@pytest.mark.parametrize("phase", ["idle", "running", "ended"])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], **FIXED)
@given(payload=payloads, key=st.sampled_from(TOPICS), query=st.sampled_from(QUERIES))
def test_no_message_crashes_a_handler_of_the_coordinator_or_an_agent(phase, payload, key, query, caplog):
    _quiet(caplog)
    w = world(phase)
    msg = decoded(payload)
    if msg is not None:
        w.deliver(key, msg)
        w.bus.request(query, payload=msg)
    w.settle()


@settings(max_examples=300, deadline=None, **FIXED)
@given(payload=payloads)
def test_decoding_raises_nothing_but_a_protocol_error(payload):
    decoded(payload)


def _report(agent: int) -> AgentReport:
    """Agent ``agent``'s real report of trial 1, as of a world's trial 1 (its nonce)."""
    real = next(m for key, m in REAL["report"] if m.agent == agent and m.iteration == 1)
    return dataclasses.replace(real, nonce=NONCE)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], **FIXED)
@given(rows=st.integers(-3, 3), profile_rows=st.integers(-2, 2), p=st.integers(-2, 2), n=st.integers(-1, 1),
       samples=st.integers(-2, 2), base=st.sampled_from([0, 1, 7]))
def test_a_report_the_metrics_cannot_use_is_refused_and_an_exact_one_taken(rows, profile_rows, p, n, samples, base,
                                                                          caplog):
    """Reports valid for the codec whose lengths are off by a few rows or columns (the
    probe's report of S + 1 rows): the coordinator refuses them, counted, and computes the
    trial from the rest; the exact report is taken."""
    _quiet(caplog)
    w = world("ended")
    good = _report(1)
    S_k, S = good.q.shape[0], good.alpha.shape[0]
    nj, pj = good.q.shape[1], good.theta.shape[1]
    arr = lambda r, c: np.zeros((max(r, 0), max(c, 1)))  # noqa: E731
    bad = dataclasses.replace(
        good, samples=max(0, good.samples + samples), base=good.base + base,
        q=arr(S_k + rows, nj + n), qd=arr(S_k + rows, nj + n), tau_l=arr(S_k + rows, nj + n),
        tau=arr(S_k + rows, nj + n), delta=arr(S_k + rows, nj + n),
        alpha=np.zeros(max(S + profile_rows, 0)), theta=arr(S + profile_rows, pj + p),
        sigma=arr(S + profile_rows, nj + n), r=arr(S + profile_rows, nj + n))
    msg = decoded(encode(bad))
    exact = rows == profile_rows == p == n == base == 0 and good.samples + samples >= 0 and samples == 0
    if msg is None:  # the codec's own checks
        assert not exact
        return
    w.deliver(keys.agent_report(NAME, 1), msg)
    assert w.node.co.complete() == exact
    if not exact:
        assert sum(w.node.co.refused.values()) == 1
        w.deliver(keys.agent_report(NAME, 1), good)
    result = w.node.co.result()
    assert result.agents[1].metrics["gamma_rms"] == result.agents[1].metrics["gamma_rms"]  # a number, not a crash


def test_the_probe_s_report_of_one_row_too_many_is_refused_and_counted(caplog):
    """Issue 23: a report claiming samples = S_k + 1 (one row more, otherwise valid) passed
    the codec, and Coordinator.result() raised 'operands could not be broadcast'."""
    w = world("ended")
    good = _report(1)
    S_k = good.samples
    grow = lambda a: np.vstack([a, a[-1:]])  # noqa: E731
    bad = dataclasses.replace(good, samples=S_k + 1, q=grow(good.q), qd=grow(good.qd), tau_l=grow(good.tau_l),
                              tau=grow(good.tau), delta=grow(good.delta))
    msg = decode(encode(bad))  # the codec takes it: every array is consistent with samples
    with caplog.at_level(logging.WARNING):
        w.deliver(keys.agent_report(NAME, 1), msg)
        w.deliver(keys.agent_report(NAME, 1), msg)
    assert not w.node.co.complete()
    assert w.node.co.refused == {"a report whose samples or status are not the trial's end": 2}
    assert caplog.text.count("refused a message (a report whose samples") == 1  # logged once
    w.deliver(keys.agent_report(NAME, 1), good)
    assert w.node.co.complete()
    w.node.co.result()


def test_a_halt_or_an_ending_that_does_not_name_its_sender_is_refused(caplog):
    """Issue 23, item 5: agent 2 sent a halt whose cause named agent 1 ('safety stop:
    agent 1, ...'); the trial ended for the team, and the record blamed agent 1. Now the
    halt is kept (agent 2 did stop there) but its cause is refused: the trial's status
    names agent 2."""
    w = world("running")
    co = w.node.co
    lie = Halted(experiment=NAME, iteration=1, nonce=co._running.nonce, agent=2, samples=0, heard=[], cause=ends.status(
        ends.SAFETY, "agent 1, |q2'| = 10.42 rad/s above 10 at sample 0", agent=1, sample=0))
    with caplog.at_level(logging.WARNING):
        w.deliver(keys.agent_halted(NAME, 2), lie)
    assert co.refused == {"a halt whose cause does not name its sender": 1}
    assert "does not name its sender" in caplog.text
    w.agents[1].runner.advance = type(w.agents[1].runner).advance.__get__(w.agents[1].runner)
    w.bus.poll()
    end = co._end
    assert end is not None and end.status.agent == 2 and "agent 1" not in end.status.text, end
    assert end.status.text.startswith("error: agent 2 halted at sample 0 giving a cause that does not name it")


@pytest.mark.parametrize("shape", BAD_SHAPES[:4], ids=["2**32 x 2**32", "0-d", "2**70", "True"])
@pytest.mark.parametrize("field", ["theta", "q"])
def test_malformed_array_shapes_are_protocol_errors(shape, field):
    data = msgpack.unpackb(encode(_report(1)))
    data[field] = shape
    with pytest.raises(ProtocolError, match=f"field {field}|report: {field}"):
        decode(msgpack.packb(data))


def test_a_trial_start_an_agent_cannot_run_is_refused_and_counted(caplog):
    w = world("idle")
    start = REAL["trial_start"][0][1]
    for bad in (dataclasses.replace(start, M_d=[1.0]), dataclasses.replace(start, P=[1.0, 2.0, 3.0]),
                dataclasses.replace(start, M_d=[0.0, 1.0]), dataclasses.replace(start, C_d=[0.1, 0.1]),
                dataclasses.replace(start, dt=start.dt * 2), dataclasses.replace(start, nominal=start.nominal + 1),
                dataclasses.replace(start, samples=start.nominal + 1)):
        msg = decode(encode(bad))
        with caplog.at_level(logging.WARNING):
            w.deliver(keys.trial_start(NAME), msg)
    svc = w.agents[0]
    assert svc.trial is None
    assert sum(v for r, v in svc.dropped.items() if r.startswith("a trial start")) == 7
    assert isinstance(start, TrialStart) and isinstance(REAL["trial_end"][0][1], TrialEnd)


chunk_text = st.text(alphabet=st.characters(blacklist_characters="/"), min_size=1, max_size=12)


@settings(max_examples=150, deadline=None, **FIXED)
@given(events=st.lists(st.tuples(
    st.one_of(st.builds(lambda a: keys.agent_alive(NAME, a), st.one_of(st.integers(0, 2 ** 64), chunk_text)),
              st.builds(keys.router_session, chunk_text, chunk_text),
              st.builds(lambda a, z: keys.router_session(a, z), st.sampled_from(["agent-1", "agent-2", "coordinator"]),
                        st.sampled_from(["a" * 32, "b" * 32]))),
    st.booleans()), max_size=8))
def test_no_presence_or_session_token_crashes_the_coordinator(events):
    """The token handlers take keys, not messages: any key their patterns can match, coming
    and going in any order, before and during a trial."""
    for phase in ("idle", "running"):
        w = world(phase)
        for key, alive in events:
            if key.startswith(keys.root(NAME)):
                w.node._on_token(key, alive)
            else:
                w.node._on_session(key, alive)
        w.bus.poll()
        w.node.ready()


def test_messages_of_the_running_trial_with_another_starts_nonce_are_refused(caplog):
    """Issue 23, item 2: a halt, a report, a stop or an end of trial 1 that does not carry
    trial 1's nonce was sent by a session that never saw this start (a twin of a
    credential, before the trial) or replayed from a recording: each is refused, counted,
    and changes nothing."""
    from dilic.protocol.messages import NOT_THIS_START, TrialStop

    _quiet(caplog)
    other = NONCE + 1
    w = world("running")
    w.deliver(keys.agent_halted(NAME, 2), Halted(experiment=NAME, iteration=1, nonce=other, agent=2, samples=0,
                                                  heard=[], cause=None))
    assert w.node.co.refused == {NOT_THIS_START.format("halt"): 1} and not w.node.co._halts
    w.deliver(keys.trial_stop(NAME), TrialStop(experiment=NAME, iteration=1, nonce=other, reason="replayed"))
    w.deliver(keys.trial_end(NAME), TrialEnd(experiment=NAME, iteration=1, nonce=other, samples=0,
                                             status=ends.COMPLETED))
    agent1 = w.agents[0]
    assert agent1.dropped == {NOT_THIS_START.format("trial stop"): 1, NOT_THIS_START.format("trial end"): 1}
    assert agent1.trial is not None and agent1.trial.stop_at == agent1.trial.samples  # still running, not stopped
    w = world("ended")
    w.deliver(keys.agent_report(NAME, 1), dataclasses.replace(_report(1), nonce=other))
    assert w.node.co.refused == {NOT_THIS_START.format("report"): 1} and not w.node.co.complete()
    w.deliver(keys.agent_report(NAME, 1), _report(1))
    assert w.node.co.complete()
