"""Messages, codec and keys: everything round-trips, bad payloads are refused with the reason."""

import math

import msgpack
import numpy as np
import pytest

from dilic.agents.config import Experiment
from dilic.agents.coordinator import agent_slice
from dilic.agents.errors import ProtocolError
from dilic.protocol import keys
from dilic.protocol.codec import decode, encode
from dilic.protocol.messages import (
    PROTOCOL_VERSION, AgentReport, AgentState, End, Ending, Halted, Hello, Status, StopRequest, TeamStatus, TrialEnd,
    TrialStart, TrialStop, validate,
)

STATE = dict(v=PROTOCOL_VERSION, kind="state", experiment="paper", iteration=3, sample=17, agent=2,
             q=[0.1, 0.2], qd=[-0.3, 0.4], tau_l=[0.0, 1.5], gamma_hat=[0.01, -0.02])


def report(S_k=5, S=8):
    rng = np.random.default_rng(1)
    arr = lambda *shape: rng.normal(size=shape)  # noqa: E731
    return AgentReport(experiment="paper", iteration=2, agent=1, samples=S_k, status=Ending(kind="complete"), base=1,
                       q=arr(S_k, 2), qd=arr(S_k, 2), tau_l=arr(S_k, 2), tau=arr(S_k, 2), delta=arr(S_k, 2),
                       alpha=arr(S), theta=arr(S, 3), sigma=arr(S, 2), r=arr(S, 2))


MESSAGES = [
    AgentState(**{k: v for k, v in STATE.items() if k not in ("v", "kind")}),
    TrialStart(experiment="paper", iteration=1, samples=100, M_d=[1.0, 1.0], C_d=[15.5, 15.5], K_d=[7.5, 7.5], P=[10.0, 10.0]),
    TrialStop(experiment="paper", iteration=4, reason="stop requested"),
    TrialStop(experiment="paper", iteration=4, reason="stopped: stop requested", at_sample=1200),
    Halted(experiment="paper", iteration=4, agent=2, samples=1199, heard=[[1, 1199]],
           cause=Ending(kind="safety stop", detail="agent 2, |q2'| = 10.42 rad/s above 10 at sample 1199", agent=2,
                        sample=1199)),
    Halted(experiment="paper", iteration=4, agent=1, samples=1200, cause=None, heard=[[2, 1199]]),
    TrialEnd(experiment="paper", iteration=4, samples=1199, status=Ending(kind="stopped", detail="stop requested")),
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
    fields = ["iteration", "sample", "agent", "experiment", "q", "qd", "tau_l", "gamma_hat"]
    for _ in range(400):
        d = dict(STATE)
        for f in rng.choice(fields, size=int(rng.integers(1, 3)), replace=False):
            d[f] = values[int(rng.integers(len(values)))]
        try:
            schema = validate("state", dict(d))
            ok = len(schema.q) == len(schema.qd) == len(schema.tau_l) == len(schema.gamma_hat) >= 1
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
