"""msgpack encoding of the messages, with strict decoding.

A message is a msgpack map of its fields; a numpy array travels as
``[shape, little-endian float64 bytes]``. :func:`decode` refuses, with a
:class:`ProtocolError` saying why: bytes that are not msgpack, a payload that is
not a map, a wrong protocol version, an unknown kind, a missing or unknown
field, a vector or array of the wrong shape, or a non-finite number.

A message larger than :data:`CHUNK` bytes travels as :class:`Chunk` parts on its
own key (:func:`chunks`): Zenoh's low-latency transport does not fragment, and a
message must fit in one batch (64 KiB). :class:`Reassembler` joins them.
"""

from __future__ import annotations

import threading
from typing import Any

import msgpack
import numpy as np
from pydantic import ValidationError

from dilic.agents.errors import ProtocolError

from .messages import KINDS, PROTOCOL_VERSION, AgentReport, AgentState, Chunk, Message, validate

_FIELDS = {cls: tuple(cls.__dataclass_fields__) for cls in KINDS.values()}
_ARRAYS = ("q", "qd", "tau_l", "tau", "delta", "alpha", "theta", "sigma", "r")


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [list(v.shape), np.ascontiguousarray(v, dtype="<f8").tobytes()]
    if hasattr(v, "model_dump"):
        return v.model_dump(mode="json")
    if hasattr(v, "__dataclass_fields__"):
        return {f: _plain(getattr(v, f)) for f in v.__dataclass_fields__}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def encode(message: Message) -> bytes:
    if type(message) is AgentState:  # the hot path: every agent, every sample
        m = message
        return msgpack.packb({"v": m.v, "kind": m.kind, "experiment": m.experiment, "iteration": m.iteration,
                              "sample": m.sample, "agent": m.agent, "q": m.q, "qd": m.qd, "tau_l": m.tau_l,
                              "gamma_hat": m.gamma_hat})
    return msgpack.packb({f: _plain(getattr(message, f)) for f in _FIELDS[type(message)]})


def _array(name: str, v: Any) -> np.ndarray:
    if not (isinstance(v, list) and len(v) == 2 and isinstance(v[0], list) and isinstance(v[1], bytes)):
        raise ProtocolError(f"field {name}: expected [shape, bytes] of a float64 array")
    shape, raw = v
    if not all(isinstance(d, int) and d >= 0 for d in shape) or len(raw) != 8 * int(np.prod(shape)):
        raise ProtocolError(f"field {name}: {len(raw)} bytes do not fill shape {shape}")
    return np.frombuffer(raw, dtype="<f8").reshape(shape).astype(np.float64)


def decode(payload: bytes) -> Message:
    """A validated message from bytes; raises :class:`ProtocolError` saying what is wrong."""
    if not payload:
        raise ProtocolError("empty payload")
    try:
        data = msgpack.unpackb(payload, strict_map_key=True)
    except Exception as err:  # msgpack raises several types for garbage
        raise ProtocolError(f"not msgpack ({type(err).__name__})") from None
    if not isinstance(data, dict):
        raise ProtocolError(f"payload is a {type(data).__name__}, expected a map")
    v = data.get("v")
    if v != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {v!r}, expected {PROTOCOL_VERSION}")
    kind = data.get("kind")
    if kind not in KINDS:
        raise ProtocolError(f"unknown kind {kind!r}; known: {', '.join(sorted(KINDS))}")
    if kind == "state":
        return _state(data)
    if kind == "report":
        for name in _ARRAYS:
            if name in data:
                data[name] = _array(name, data[name])
    try:
        msg = validate(kind, data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or kind
        raise ProtocolError(f"{kind}: {where}: {first['msg'].removeprefix('Value error, ')}") from None
    _check_shapes(msg)
    return msg


_STATE_FIELDS = frozenset(AgentState.__dataclass_fields__)


def _state(d: dict) -> AgentState:
    """The per-sample hot path. A state whose every field has exactly the type we
    send (text, whole numbers, lists of floats) is checked here, in a fraction of
    the schema's time; anything else goes through the pydantic schema, so the
    verdict is always the schema's (tests/test_protocol.py holds the two together)."""
    if len(d) == len(_STATE_FIELDS):
        exp, it, sa, ag = d.get("experiment"), d.get("iteration"), d.get("sample"), d.get("agent")
        q, qd, tl, g = d.get("q"), d.get("qd"), d.get("tau_l"), d.get("gamma_hat")
        if (type(exp) is str and type(it) is int and type(sa) is int and type(ag) is int
                and it >= 1 and sa >= 0 and ag >= 1 and type(q) is list and type(qd) is list and type(tl) is list
                and type(g) is list and len(q) == len(qd) == len(tl) == len(g) >= 1):
            vals = q + qd + tl + g
            if all(type(x) is float for x in vals):
                x = sum(vals)
                if x - x == 0.0:  # a finite sum: no inf or nan among them
                    return AgentState(experiment=exp, iteration=it, sample=sa, agent=ag, q=q, qd=qd, tau_l=tl,
                                      gamma_hat=g)
    try:
        msg = validate("state", d)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "state"
        raise ProtocolError(f"state: {where}: {first['msg'].removeprefix('Value error, ')}") from None
    _check_shapes(msg)
    return msg


def _check_shapes(msg: Message) -> None:
    if isinstance(msg, AgentState):
        if not len(msg.q) == len(msg.qd) == len(msg.tau_l) == len(msg.gamma_hat) >= 1:
            raise ProtocolError(f"state: q, qd, tau_l, gamma_hat have lengths {len(msg.q)}, {len(msg.qd)}, "
                                f"{len(msg.tau_l)}, {len(msg.gamma_hat)}")
    elif isinstance(msg, AgentReport):
        S_k, n = msg.samples, msg.q.shape[-1] if msg.q.ndim == 2 else -1
        for name in ("q", "qd", "tau_l", "tau", "delta"):
            if getattr(msg, name).shape != (S_k, n):
                raise ProtocolError(f"report: {name} has shape {getattr(msg, name).shape}, expected ({S_k}, n)")
        S = len(msg.alpha)
        if msg.alpha.ndim != 1 or msg.sigma.shape != (S, n) or msg.r.shape != (S, n) or msg.theta.shape[0] != S:
            raise ProtocolError("report: profiles have inconsistent shapes")


CHUNK = 32 * 1024  # bytes of a message per chunk: a chunk with its headers fits in one 64 KiB batch
MAX_BYTES = 1 << 30  # the largest message joined: 1 GiB, zenoh's own default bound on a message


def chunks(payload: bytes, msg_id: int, limit: int = CHUNK) -> list[bytes]:
    """``payload`` as it goes on the wire: itself if it fits in ``limit`` bytes,
    else the encoded :class:`Chunk` parts of it, to be sent in this order."""
    if len(payload) <= limit:
        return [payload]
    count = -(-len(payload) // limit)
    return [msgpack.packb({"v": PROTOCOL_VERSION, "kind": "chunk", "id": msg_id, "index": i, "count": count,
                           "data": payload[i * limit:(i + 1) * limit]}) for i in range(count)]


class Reassembler:
    """Joins the chunks of messages, one message at a time per source (a key, or a
    key and a replier): a sender puts a message's parts in order on one reliable
    stream, so a part out of its place means parts were lost, and the message is
    dropped. A message begun and never finished is replaced by the next one."""

    def __init__(self) -> None:
        self._pending: dict[object, tuple[int, int, list[bytes], int]] = {}  # source: id, count, parts, bytes
        self._lock = threading.Lock()  # zenoh may deliver from more than one thread
        self.lost = 0  # messages begun and never finished

    def add(self, source: object, chunk: Chunk) -> bytes | None:
        """The whole message's bytes once ``chunk`` completes it, else None; raises
        :class:`ProtocolError` for a part out of its place or a message too large."""
        with self._lock:
            if chunk.index == 0:
                if source in self._pending:
                    self.lost += 1
                entry = (chunk.id, chunk.count, [], 0)
            else:
                entry = self._pending.pop(source, None)
                if entry is None or entry[:2] != (chunk.id, chunk.count) or len(entry[2]) != chunk.index:
                    if entry is not None:
                        self.lost += 1
                    raise ProtocolError(f"chunk {chunk.index} of {chunk.count} of message {chunk.id} came out of "
                                        "its place (parts were lost): the message is dropped")
            msg_id, count, parts, size = entry
            size += len(chunk.data)
            if size > MAX_BYTES:
                self._pending.pop(source, None)
                raise ProtocolError(f"chunked message {msg_id} is larger than {MAX_BYTES} bytes: dropped")
            parts.append(chunk.data)
            if len(parts) == count:
                self._pending.pop(source, None)
                return b"".join(parts)
            self._pending[source] = (msg_id, count, parts, size)
            return None


def decode_part(payload: bytes, reassembler: Reassembler, source: object) -> Message | None:
    """:func:`decode` for a payload that may be a chunk: the message, or None while
    its chunks are still coming; raises :class:`ProtocolError` as decode does."""
    msg = decode(payload)
    if type(msg) is not Chunk:
        return msg
    whole = reassembler.add(source, msg)
    if whole is None:
        return None
    msg = decode(whole)
    if type(msg) is Chunk:
        raise ProtocolError("a chunk holds a chunk")
    return msg
