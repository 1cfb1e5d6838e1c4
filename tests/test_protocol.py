"""Messages, codec and keys: everything round-trips, bad payloads are refused with the reason."""

import math

import msgpack
import numpy as np
import pytest

from dilic.agents.config import Experiment
from dilic.agents.services.coordinator import agent_slice
from dilic.agents.errors import ProtocolError
from dilic.protocol import keys
from dilic.protocol.codec import CHUNK, Reassembler, chunks, decode, decode_part, encode
from dilic.protocol.messages import (
    PROTOCOL_VERSION, AgentReport, AgentState, Chunk, End, Ending, Halted, Hello, Status, StopRequest, TeamStatus,
    TrialEnd, TrialStart, TrialStop, validate,
)

STATE = dict(v=PROTOCOL_VERSION, kind="state", experiment="paper", iteration=3, nonce=2**53 - 1, sample=17, agent=2,
             q=[0.1, 0.2], qd=[-0.3, 0.4], tau_l=[0.0, 1.5], gamma_hat=[0.01, -0.02], tau=[2.5, -0.5])


def report(S_k=5, S=8):
    rng = np.random.default_rng(1)
    arr = lambda *shape: rng.normal(size=shape)  # noqa: E731
    return AgentReport(experiment="paper", iteration=2, nonce=77, agent=1, samples=S_k, status=Ending(kind="complete"), base=1,
                       q=arr(S_k, 2), qd=arr(S_k, 2), tau_l=arr(S_k, 2), tau=arr(S_k, 2), delta=arr(S_k, 2),
                       alpha=arr(S), theta=arr(S, 3), sigma=arr(S, 2), r=arr(S, 2))


MESSAGES = [
    AgentState(**{k: v for k, v in STATE.items() if k not in ("v", "kind")}),
    TrialStart(experiment="paper", iteration=1, nonce=5, samples=100, dt=0.001, nominal=12000, M_d=[1.0, 1.0], C_d=[15.5, 15.5], K_d=[7.5, 7.5], P=[10.0, 10.0]),
    TrialStop(experiment="paper", iteration=4, nonce=5, reason="stop requested"),
    TrialStop(experiment="paper", iteration=4, nonce=5, reason="stopped: stop requested", at_sample=1200),
    Halted(experiment="paper", iteration=4, nonce=5, agent=2, samples=1199, heard=[[1, 1199]],
           cause=Ending(kind="safety stop", detail="agent 2, |q2'| = 10.42 rad/s above 10 at sample 1199", agent=2,
                        sample=1199)),
    Halted(experiment="paper", iteration=4, nonce=5, agent=1, samples=1200, cause=None, heard=[[2, 1199]]),
    TrialEnd(experiment="paper", iteration=4, nonce=5, samples=1199, status=Ending(kind="stopped", detail="stop requested")),
    Hello(experiment="paper", agent=2, heard=[1]),
    StopRequest(experiment="paper", reason="accepted"),
    End(experiment="paper", reason="experiment over"),
    TeamStatus(experiment="paper", iteration=2, iterations=5, alive=[1, 2],
               agents=[Status(experiment="paper", agent=1, iteration=2, sample=40, running=True, refused=0)]),
    agent_slice(Experiment(), 1),
    agent_slice(Experiment(), 2),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.kind)
def test_round_trip_is_exact(msg):
    assert decode(encode(msg)) == msg


def test_report_round_trips_its_arrays_bit_for_bit():
    rep = report()
    back = decode(encode(rep))
    for name in ("q", "qd", "tau_l", "tau", "delta", "alpha", "theta", "sigma", "r"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rep, name))
        assert getattr(back, name).dtype == np.float64


def pack(**changes):
    d = {**STATE, **changes}
    return msgpack.packb({k: v for k, v in d.items() if v is not ...})


@pytest.mark.parametrize("payload, reason", [
    (b"", "empty payload"),
    (b"\xc1\xc1\xc1", "not msgpack"),
    (msgpack.packb([1, 2, 3]), "expected a map"),
    (pack(v=PROTOCOL_VERSION + 1), f"protocol version {PROTOCOL_VERSION + 1}, expected {PROTOCOL_VERSION}"),
    (pack(v=...), "protocol version None"),
    (pack(kind="teleport"), "unknown kind 'teleport'"),
    (pack(q=[0.1]), "lengths 1, 2, 2"),
    (pack(q=[float("nan"), 0.0]), "non-finite"),
    (pack(qd=[float("inf"), 0.0]), "non-finite"),
    (pack(tau_l="zero"), "expected a list"),
    (pack(tau=[0.5]), "state: tau has 1 entries; give 2"),
    (pack(tau=[0.5, float("nan")]), "non-finite"),
    (pack(q=[True, 0.0]), "expected a number"),
    (pack(sample=-1), "sample"),
    (pack(agent=0), "agent"),
    (pack(iteration=1.5), "iteration"),
    (pack(extra=1), "state: extra: Unexpected keyword argument"),
    (pack(q=...), "state: q: Field required"),
])
def test_bad_state_payloads_are_refused_with_the_reason(payload, reason):
    with pytest.raises(ProtocolError, match=reason.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        decode(payload)


def test_fast_state_path_agrees_with_the_schema(rng):
    """The written-out state checks give the pydantic schema's verdict on random payloads."""
    values = [0, 1, -1, 2, 1.5, "x", True, None, [0.1, 0.2], [1, 2], [math.nan, 0.0], [], [0.1, "a"], {"a": 1}]
    fields = ["iteration", "sample", "agent", "experiment", "q", "qd", "tau_l", "gamma_hat", "tau"]
    for _ in range(400):
        d = dict(STATE)
        for f in rng.choice(fields, size=int(rng.integers(1, 3)), replace=False):
            d[f] = values[int(rng.integers(len(values)))]
        try:
            schema = validate("state", dict(d))
            ok = (len(schema.q) == len(schema.qd) == len(schema.tau_l) == len(schema.gamma_hat) >= 1
                  and len(schema.tau) in (0, len(schema.q)))
        except Exception:
            ok = False
        try:
            decode(msgpack.packb(d))
            fast = True
        except ProtocolError:
            fast = False
        assert fast == ok, (d, fast, ok)


def test_report_with_inconsistent_shapes_is_refused():
    rep = report()
    rep.q = rep.q[:-1]
    with pytest.raises(ProtocolError, match="report: q has shape"):
        decode(encode(rep))
    data = msgpack.unpackb(encode(report()))
    data["tau"] = [[5, 2], b"\x00" * 16]
    with pytest.raises(ProtocolError, match="do not fill shape"):
        decode(msgpack.packb(data))


def test_keys():
    assert keys.agent_state("paper", 3) == "dilic/paper/agent/3/state"
    assert keys.agent_id("dilic/paper/agent/12/report") == 12
    assert keys.agent_id("dilic/paper/alive/agent/7") == 7
    assert keys.agent_id("dilic/paper/trial/start") is None


def test_the_wire_schema_changes_only_with_the_protocol_version():
    from dilic.protocol.messages import PROTOCOL_VERSION

    from .schema_snapshot import fingerprint, recorded

    known = recorded().get(str(PROTOCOL_VERSION))
    assert known is not None, (f"protocol {PROTOCOL_VERSION} has no recorded schema: "
                               f"run .venv/bin/python -m tests.schema_snapshot")
    assert fingerprint() == known, ("a message's schema changed, but PROTOCOL_VERSION did not: bump it "
                                    "(protocol/messages.py), then run .venv/bin/python -m tests.schema_snapshot")


def test_a_message_larger_than_a_chunk_travels_in_parts_that_each_fit_a_batch_and_join_bit_for_bit():
    rep = report(S_k=3000, S=3000)  # 3000 x 18 floats: about 430 KB
    data = encode(rep)
    parts = chunks(data, msg_id=41)
    assert len(parts) == -(-len(data) // CHUNK) > 1
    assert all(len(p) <= CHUNK + 100 < 65535 for p in parts)  # one batch of Zenoh's, with its headers
    joiner = Reassembler()
    got = [decode_part(p, joiner, "agent/1/report") for p in parts]
    assert got[:-1] == [None] * (len(parts) - 1)
    for name in ("q", "tau", "alpha", "theta", "r"):
        np.testing.assert_array_equal(getattr(got[-1], name), getattr(rep, name))
    small = encode(End(experiment="paper", reason="over"))
    assert chunks(small, msg_id=42) == [small]  # a message that fits goes as itself


def test_chunks_out_of_their_place_drop_their_message_with_the_reason_and_the_next_one_joins():
    data = encode(report(S_k=3000, S=3000))
    a, b = chunks(data, msg_id=1), chunks(data, msg_id=2)
    joiner = Reassembler()
    decode_part(a[0], joiner, "k")
    with pytest.raises(ProtocolError, match="a chunk came out of its place"):
        decode_part(a[2], joiner, "k")  # part 1 lost
    assert joiner.lost == 1
    for stray in a[1], a[3]:  # the rest of the dropped message: refused, never joined
        with pytest.raises(ProtocolError, match="came out of its place"):
            decode_part(stray, joiner, "k")
    decode_part(b[0], joiner, "other")  # another source's message goes on beside
    decode_part(a[0], joiner, "k")
    decode_part(b[0], joiner, "k")  # a new message before the last one ended: that one is lost
    assert joiner.lost == 2
    assert [decode_part(p, joiner, "k") for p in b[1:]][-1].samples == 3000


def test_a_chunk_that_holds_a_chunk_or_says_too_few_parts_is_refused():
    inner = chunks(encode(report(S_k=3000, S=3000)), msg_id=1)[0]
    outer = chunks(inner, msg_id=2, limit=len(inner) // 2 + 1)
    joiner = Reassembler()
    decode_part(outer[0], joiner, "k")
    with pytest.raises(ProtocolError, match="a chunk holds a chunk"):
        decode_part(outer[1], joiner, "k")
    lone = msgpack.packb({"v": PROTOCOL_VERSION, "kind": "chunk", "id": 1, "index": 0, "count": 1, "data": b"x"})
    with pytest.raises(ProtocolError, match="count"):
        decode(lone)
    assert isinstance(decode(msgpack.packb({"v": PROTOCOL_VERSION, "kind": "chunk", "id": 1, "index": 0, "count": 2,
                                            "data": b"x"})), Chunk)


def test_an_agent_config_whose_start_line_is_not_a_finite_time_is_refused():
    """An agent rounds start_line / dt at the end of each trial: inf would stop it there."""
    from pathlib import Path

    from dilic.agents import config
    from dilic.agents.services.coordinator import agent_slice

    c = agent_slice(config.load(Path(__file__).parent.parent / "examples" / "three_link.toml"), 1)
    assert decode(encode(c)).start_line == 0.006
    for bad in (math.inf, math.nan, -0.001):
        c.start_line = bad
        with pytest.raises(ProtocolError, match="agent_config: start_line"):
            decode(encode(c))
