"""msgpack encoding of the messages, with strict decoding.

A message is a msgpack map of its fields; a numpy array travels as
``[shape, little-endian float64 bytes]``. :func:`decode` refuses, with a
:class:`ProtocolError` saying why: bytes that are not msgpack, a payload that is
not a map, a wrong protocol version, an unknown kind, a missing or unknown
field, a vector or array of the wrong shape, or a non-finite number.

A message larger than :data:`CHUNK` bytes travels as :class:`Chunk` parts on its
own key (:func:`chunks`): Zenoh's low-latency transport does not fragment, and a
message must fit in one batch (64 KiB). :class:`Reassembler` joins them.

A receiver bounds what it takes before decoding anything: each kind of message
has its largest size (:func:`limit`, from the key it came on), a chunked message
is refused once its parts would pass that size, the parts held for one receiver
have a total budget, and a message whose next part does not come within
:data:`CHUNK_TIMEOUT` s is dropped. :func:`decode` raises only
:class:`ProtocolError`, whatever the bytes.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import msgpack
import numpy as np
from pydantic import ValidationError

from dilic.agents.errors import ProtocolError

from . import keys
from .messages import KINDS, NONCE_BITS, PROTOCOL_VERSION, AgentReport, AgentState, Chunk, Message, validate

_FIELDS = {cls: tuple(cls.__dataclass_fields__) for cls in KINDS.values()}
_ARRAYS = {"q": 2, "qd": 2, "tau_l": 2, "tau": 2, "delta": 2, "alpha": 1, "theta": 2, "sigma": 2, "r": 2}  # ndim


def _short(v: Any) -> str:
    """A value as a refusal's reason shows it: its repr, cut (a reason is logged and
    counted, and what a sender puts in a field is not ours to print in full)."""
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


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
                              "nonce": m.nonce, "sample": m.sample, "agent": m.agent, "q": m.q, "qd": m.qd, "tau_l": m.tau_l,
                              "gamma_hat": m.gamma_hat, "tau": m.tau})
    return msgpack.packb({f: _plain(getattr(message, f)) for f in _FIELDS[type(message)]})


def _array(name: str, v: Any) -> np.ndarray:
    if not (isinstance(v, list) and len(v) == 2 and isinstance(v[0], list) and isinstance(v[1], bytes)):
        raise ProtocolError(f"field {name}: expected [shape, bytes] of a float64 array")
    shape, raw = v
    ndim = _ARRAYS[name]
    # whole numbers only (True is not a length), and the product in Python's integers:
    # numpy's would wrap around (2**32 x 2**32 is 0 in int64) or overflow
    if len(shape) != ndim or not all(type(d) is int and 0 <= d for d in shape):
        raise ProtocolError(f"field {name}: shape {_short(shape)} is not {ndim} whole numbers >= 0")
    if len(raw) != 8 * math.prod(shape):
        raise ProtocolError(f"field {name}: {len(raw)} bytes do not fill shape {_short(shape)}")
    return np.frombuffer(raw, dtype="<f8").reshape(shape).astype(np.float64)


def decode(payload: bytes) -> Message:
    """A validated message from bytes; raises :class:`ProtocolError` saying what is
    wrong, and nothing else, whatever the bytes (a sender's mistake must never reach
    a receiver's handler as a traceback)."""
    try:
        return _decode(payload)
    except ProtocolError:
        raise
    except Exception as err:  # a check missed above: still a refusal, with the reason's type
        raise ProtocolError(f"malformed message ({type(err).__name__})") from None


def _decode(payload: bytes) -> Message:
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
        raise ProtocolError(f"protocol version {_short(v)}, expected {PROTOCOL_VERSION}")
    kind = data.get("kind")
    if type(kind) is not str or kind not in KINDS:
        raise ProtocolError(f"unknown kind {_short(kind)}; known: {', '.join(sorted(KINDS))}")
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
        exp, it, sa, ag, no = d.get("experiment"), d.get("iteration"), d.get("sample"), d.get("agent"), d.get("nonce")
        q, qd, tl, g, tau = d.get("q"), d.get("qd"), d.get("tau_l"), d.get("gamma_hat"), d.get("tau")
        if (type(exp) is str and type(it) is int and type(sa) is int and type(ag) is int and type(no) is int
                and it >= 1 and sa >= 0 and ag >= 1 and 0 <= no < 2**NONCE_BITS and type(q) is list and type(qd) is list and type(tl) is list
                and type(g) is list and type(tau) is list and len(q) == len(qd) == len(tl) == len(g) >= 1
                and len(tau) in (0, len(q))):
            vals = q + qd + tl + g + tau
            if all(type(x) is float for x in vals):
                x = sum(vals)
                if x - x == 0.0:  # a finite sum: no inf or nan among them
                    return AgentState(experiment=exp, iteration=it, nonce=no, sample=sa, agent=ag, q=q, qd=qd,
                                      tau_l=tl, gamma_hat=g, tau=tau)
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
        if len(msg.tau) not in (0, len(msg.q)):
            raise ProtocolError(f"state: tau has {len(msg.tau)} entries; give {len(msg.q)} (or none, at sample 0)")
    elif isinstance(msg, AgentReport):
        for name, ndim in _ARRAYS.items():
            if getattr(msg, name).ndim != ndim:
                raise ProtocolError(f"report: {name} has {getattr(msg, name).ndim} dimensions, expected {ndim}")
        S_k, n = msg.samples, msg.q.shape[1]
        for name in ("q", "qd", "tau_l", "tau", "delta"):
            if getattr(msg, name).shape != (S_k, n):
                raise ProtocolError(f"report: {name} has shape {getattr(msg, name).shape}, expected ({S_k}, n)")
        S = len(msg.alpha)
        if msg.sigma.shape != (S, n) or msg.r.shape != (S, n) or msg.theta.shape[0] != S:
            raise ProtocolError("report: profiles have inconsistent shapes")


CHUNK = 32 * 1024  # bytes of a message per chunk: a chunk with its headers fits in one 64 KiB batch
KiB, MiB = 1 << 10, 1 << 20
# The largest encoded message of each kind a receiver takes [bytes], checked before it is
# decoded (a chunked one: before its parts are held). Each is many times what a team sends:
# a state of a 7-joint arm is under 0.4 KiB (an agent takes its neighbours' states only up
# to the size of n joints, service.state_limit), a halt or a hello a few dozen bytes per
# neighbour. A report grows with the trial (S x (n + p) floats), a slice with the model
# files it carries: those two have generous bounds here, and a receiver that knows the
# size to expect passes its own (the coordinator: its team's reports).
LIMITS = {
    "state": 4 * KiB, "hello": 16 * KiB, "halted": 64 * KiB, "status": 4 * KiB, "trial_start": 16 * KiB,
    "trial_stop": 16 * KiB, "trial_end": 16 * KiB, "end": 16 * KiB, "clock": 1 * KiB, "stop_request": 4 * KiB,
    "team_status": 4 * MiB, "report": 256 * MiB, "agent_config": 64 * MiB,
}
OTHER = 256 * KiB  # a key that is none of the team's (a recording's wildcard sees every key)
# What a query may carry: a stop its StopRequest, a clock question its ClockReading; the
# rest (the status, a slice) nothing at all.
QUERY_LIMITS = {"stop_request": 4 * KiB, "clock": 1 * KiB}
CHUNK_TIMEOUT = 10.0  # s a chunked message may wait for its next part before it is dropped
BUDGET = 512 * MiB  # bytes of unfinished chunked messages one receiver (a subscription) holds at most
MAX_BYTES = 1 << 30  # the largest message joined at all: 1 GiB, zenoh's own default bound on a message


def limit(key: str) -> int:
    """The largest message taken on ``key`` (a query's key: the largest answer) [bytes]."""
    return LIMITS.get(keys.kind_of(key), OTHER)


def query_limit(key: str) -> int:
    """The largest payload a query on ``key`` may carry [bytes] (0: none)."""
    return QUERY_LIMITS.get(keys.kind_of(key), 0)


def check_size(key: str, size: int, bound: int) -> None:
    """Refuse a payload of ``size`` bytes on ``key`` beyond ``bound``, before anything decodes it."""
    if size > bound:
        what = keys.kind_of(key) or "message"
        raise ProtocolError(f"a {what} payload of more than {bound} bytes (refused undecoded)" if bound else
                            f"a payload on a {what} query, which carries none (refused undecoded)")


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
    dropped. A message begun and never finished is replaced by the next one, or
    dropped once ``timeout`` s pass without its next part.

    What it holds is bounded: a message of more than ``limit(source)`` bytes is
    refused at its first part (``count`` parts of that part's size) or as soon as
    its parts pass the bound; and all the unfinished messages together hold at most
    ``budget`` bytes (a message that would pass it is refused, the others kept).
    """

    def __init__(self, limit=MAX_BYTES, budget: int = BUDGET, timeout: float = CHUNK_TIMEOUT,
                 clock=time.monotonic) -> None:
        """``limit``: bytes, or a function of the source giving them."""
        self._limit = limit if callable(limit) else (lambda source, n=limit: n)
        self.budget, self.timeout, self._clock = budget, timeout, clock
        # source: id, count, parts, bytes, the time of its last part
        self._pending: dict[object, tuple[int, int, list[bytes], int, float]] = {}
        self._lock = threading.Lock()  # zenoh may deliver from more than one thread
        self.held = 0  # bytes of unfinished messages
        self.lost = 0  # messages begun and never finished
        self.expired = 0  # of them, dropped for want of their next part
        self.expired_sources: list[object] = []  # of those dropped within add(), for the owner to report

    def _pop(self, source: object):
        entry = self._pending.pop(source, None)
        if entry is not None:
            self.held -= entry[3]
        return entry

    def sweep(self, now: float | None = None) -> list[object]:
        """Drop the messages whose next part is more than ``timeout`` s late; returns their sources."""
        now = self._clock() if now is None else now
        with self._lock:
            stale = [s for s, e in self._pending.items() if now - e[4] > self.timeout]
            for s in stale:
                self._pop(s)
            self.lost += len(stale)
            self.expired += len(stale)
            return stale

    def add(self, source: object, chunk: Chunk) -> bytes | None:
        """The whole message's bytes once ``chunk`` completes it, else None; raises
        :class:`ProtocolError` for a part out of its place or a message too large."""
        now = self._clock()
        if self._pending:
            self.expired_sources.extend(self.sweep(now))
        bound = min(self._limit(source), MAX_BYTES)
        with self._lock:
            if chunk.index == 0:
                if self._pop(source) is not None:
                    self.lost += 1
                if (chunk.count - 1) * len(chunk.data) >= bound:  # every part but the last is as long as the first
                    raise ProtocolError(f"a chunked message larger than the {bound} bytes taken on its key: "
                                        "refused at its first part")
                entry = (chunk.id, chunk.count, [], 0, now)
            else:
                entry = self._pop(source)
                if entry is None or entry[:2] != (chunk.id, chunk.count) or len(entry[2]) != chunk.index:
                    if entry is not None:
                        self.lost += 1
                    # (one reason whatever the numbers: a refusal is logged once per reason)
                    raise ProtocolError("a chunk came out of its place (parts were lost, or its message was "
                                        "refused): the message is dropped")
            msg_id, count, parts, size, _ = entry
            size += len(chunk.data)
            if size > bound:
                self.lost += 1
                raise ProtocolError(f"a chunked message is larger than the {bound} bytes taken on its key: dropped")
            if len(parts) + 1 < count and self.held + size > self.budget:
                self.lost += 1
                raise ProtocolError(f"unfinished chunked messages would hold more than {self.budget} bytes: "
                                    "this one is dropped")
            parts.append(chunk.data)
            if len(parts) == count:
                return b"".join(parts)
            self._pending[source] = (msg_id, count, parts, size, now)
            self.held += size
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
