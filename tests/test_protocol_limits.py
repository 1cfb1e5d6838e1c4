"""What a receiver takes is bounded before it decodes anything (issue 23, item 4): the
size of each kind of message, chunked messages' total and their timeout, and the
reasons a refusal is logged under."""

from __future__ import annotations

import json

import msgpack
import pytest
import zenoh

from dilic.agents.errors import ProtocolError
from dilic.agents.transport import zenoh_bus
from dilic.agents.transport.zenoh_bus import REASONS, RX_MAX, ZenohBus, session_config
from dilic.protocol import codec, keys
from dilic.protocol.codec import CHUNK, Reassembler, chunks, decode, decode_part, encode
from dilic.protocol.messages import PROTOCOL_VERSION, AgentState, Chunk

from .procs import free_port, wait_until

STATE = AgentState(experiment="paper", iteration=1, nonce=9, sample=3, agent=1, q=[0.1, 0.2], qd=[0.0, 0.0], tau_l=[0.0, 0.0],
                   gamma_hat=[0.0, 0.0])


def part(msg_id: int, index: int, count: int, size: int = CHUNK) -> Chunk:
    return Chunk(id=msg_id, index=index, count=count, data=b"\0" * size)


@pytest.fixture
def pair():
    """Two Zenoh sessions on loopback: one listens, the other connects."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = ZenohBus(session_config(listen=[ep]))
    b = ZenohBus(session_config(connect=[ep]), open_timeout=10.0)
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_an_oversized_payload_is_refused_before_it_is_decoded_and_counted(pair, monkeypatch):
    a, b = pair
    decoded, got = [], []
    real = zenoh_bus.decode_part
    monkeypatch.setattr(zenoh_bus, "decode_part", lambda *args: decoded.append(len(args[0])) or real(*args))
    key = keys.agent_state("paper", 1)
    a.subscribe(key, lambda k, m: got.append(m), limit=200)
    pub = b.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE)
    wait_until(lambda: pub.matching_status.matching, 10, "the subscriber to be known")
    big = msgpack.packb({**msgpack.unpackb(encode(STATE)), "q": [0.1] * 40})
    assert 200 < len(big) < 1024
    pub.put(big)  # a valid message, but longer than this agent takes: never decoded
    pub.put(encode(STATE))  # the positive control, after it on the same stream
    wait_until(lambda: got, 10, "the small state")
    assert got == [STATE] and decoded == [len(encode(STATE))]
    assert a.refused == {"a state payload of more than 200 bytes (refused undecoded)": 1}
    # every part of a chunked message on a key whose messages fit one part: refused the same way
    parts = chunks(msgpack.packb({**msgpack.unpackb(encode(STATE)), "experiment": "x" * 100_000}), 5)
    for p in parts:
        pub.put(p)
    wait_until(lambda: a.refused["a state payload of more than 200 bytes (refused undecoded)"] == 1 + len(parts), 10,
               "the parts")
    assert decoded == [len(encode(STATE))]
    pub.undeclare()


def test_a_query_that_carries_what_its_kind_does_not_is_refused_unanswered(pair):
    a, b = pair
    a.serve(keys.team_status("paper"), lambda key, payload: STATE)
    wait_until(lambda: b.request(keys.team_status("paper"), 1.0) == STATE, 10, "the queryable")
    assert b.request(keys.team_status("paper"), 2.0, payload=STATE) is None
    assert a.refused == {"a payload on a team_status query, which carries none (refused undecoded)": 1}


def test_zenoh_itself_joins_no_message_larger_than_a_bound():
    conf = session_config(listen=[f"tcp/127.0.0.1:{free_port()}"])
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == RX_MAX
    assert RX_MAX > 2 * CHUNK  # every message dilic sends is at most one chunk


def test_each_kind_has_its_bound_and_a_query_its_own():
    assert codec.limit(keys.agent_state("paper", 3)) == 4096
    assert codec.limit(keys.agent_report("paper", 3)) > codec.limit(keys.agent_halted("paper", 3))
    assert codec.limit(keys.team_status("paper")) == codec.LIMITS["team_status"]
    assert codec.limit("dilic/paper/whatever/else") == codec.OTHER
    assert codec.query_limit(keys.team_status("paper")) == 0
    assert codec.query_limit(keys.agent_config("paper", 1)) == 0
    assert 0 < codec.query_limit(keys.stop_request("paper")) <= 4096


def test_a_chunked_message_larger_than_its_key_takes_is_refused_at_its_first_part():
    joiner = Reassembler(limit=10 * CHUNK)
    with pytest.raises(ProtocolError, match="refused at its first part"):
        joiner.add("k", part(1, 0, 10 ** 6))
    assert joiner.held == 0
    # one that says few parts but sends longer ones: refused once they pass the bound
    joiner.add("k", part(2, 0, 3))
    joiner.add("k", part(2, 1, 3, size=8 * CHUNK))
    with pytest.raises(ProtocolError, match="larger than"):
        joiner.add("k", part(2, 2, 3, size=2 * CHUNK))
    assert joiner.held == 0


def test_unfinished_chunked_messages_have_a_budget_and_a_timeout():
    now = [0.0]
    joiner = Reassembler(limit=100 * CHUNK, budget=5 * CHUNK, timeout=10.0, clock=lambda: now[0])
    for source in ("a", "b"):
        joiner.add(source, part(1, 0, 50))
        joiner.add(source, part(1, 1, 50))
    assert joiner.held == 4 * CHUNK
    joiner.add("c", part(1, 0, 50))  # the budget's last part
    with pytest.raises(ProtocolError, match="would hold more than"):
        joiner.add("c", part(1, 1, 50))
    assert joiner.held == 4 * CHUNK  # c's message dropped, a's and b's kept
    now[0] = 5.0
    joiner.add("a", part(1, 2, 50))  # a's goes on; b's stops
    now[0] = 14.0
    assert joiner.sweep() == ["b"] and joiner.expired == 1 and joiner.held == 3 * CHUNK  # b's dropped, a's kept
    with pytest.raises(ProtocolError, match="came out of its place"):
        joiner.add("b", part(1, 2, 50))
    # a message that ends is handed on and holds nothing after
    data = encode(STATE) * 3
    for p in chunks(data, 9, limit=len(data) // 2 + 1)[:-1]:
        assert decode_part(p, joiner, "d") is None
    assert joiner.held > 3 * CHUNK


def test_a_sender_that_varies_its_refusal_reasons_logs_a_bounded_number_of_lines(caplog):
    bus = ZenohBus.__new__(ZenohBus)  # the counting alone, without a session
    bus.refused, bus._count_lock = __import__("collections").Counter(), __import__("threading").Lock()
    for v in range(500):
        bus._decode("k", zenoh.ZBytes(msgpack.packb({"v": v, "kind": "state"})), 1 << 20)
    assert len(bus.refused) == REASONS + 1 and sum(bus.refused.values()) == 500
    assert len([r for r in caplog.records if "refused" in r.getMessage()]) == REASONS + 1
    # and a reason never prints a sender's field in full
    with pytest.raises(ProtocolError) as err:
        decode(msgpack.packb({"v": "x" * 10 ** 6, "kind": "state"}))
    assert len(str(err.value)) < 120
    assert msgpack.unpackb(encode(STATE))["v"] == PROTOCOL_VERSION
