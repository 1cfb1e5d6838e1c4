"""The Zenoh bus: the only module of dilic that imports zenoh.

Each process opens one session. Handlers run where the message arrives, on
zenoh's callback thread, one at a time under the bus's lock (``bus.lock``): a
hand-off to another thread cost about a third of a lock-step
(docs/benchmarks.md). Whatever else touches the services (a process's main loop:
watchdog, status, starting trials) holds the same lock. A payload that does not
decode is counted and logged once per reason, never handed on.

What a thread publishes while it holds the lock goes out when it lets go of it,
in the order of the lock's holders (:class:`PublishingLock`). A put can block inside Zenoh on what another
of Zenoh's callback threads holds while it waits for the lock; putting under the
lock deadlocked a coordinator that way (under load, on the low-latency
transport: one callback thread in a put of a trial end, holding the lock, the
other waiting for the lock, the team held for good).

A message larger than one chunk (32 KiB, less when the configuration's batch is
smaller) is put, or replied, as chunks in order and joined by the receiver
(protocol.codec): Zenoh's low-latency transport does not fragment.

What a session takes is bounded before anything is decoded: no Zenoh message of
more than :data:`RX_MAX` bytes is joined by Zenoh itself (every message dilic sends
is at most one chunk), each key takes the size of its kind of message
(``codec.limit``; a subscriber may pass a tighter one), a query payload that of its
kind (``codec.query_limit``: none for a status), and unfinished chunked messages
have a budget and a timeout (``codec.Reassembler``).
"""

from __future__ import annotations

import collections
import itertools
import json
import logging
import os
import queue
import random
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from dilic.protocol import keys
from dilic.protocol import codec
from dilic.protocol.codec import CHUNK, Reassembler, chunks, decode, decode_part, encode
from dilic.protocol.messages import Chunk, Message

from ..errors import ConfigError, ProtocolError, TransportError
from .bus import Bus, Handler

log = logging.getLogger(__name__)

RX_MAX = 1 << 20  # bytes: Zenoh's bound on a message it joins from fragments (its default: 1 GiB)
PART_MAX = CHUNK + 1024  # bytes of one payload on the wire: a message that fits a chunk, or a chunk with its header
REASONS = 64  # distinct refusal reasons logged and counted apart; the rest count together
OTHERS = "other reasons (not logged one by one)"
SWEEP = 1.0  # s between looks for chunked messages that stopped coming


def session_config(
    *, zenoh_config: str | Path | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
    mode: str | None = None, lowlatency: bool = False,
) -> zenoh.Config:
    """A session configuration: from a JSON5 file, else ``ZENOH_CONFIG``, else the
    defaults; ``listen``/``connect`` endpoints are added on top, and with explicit
    endpoints multicast scouting is turned off (teams name their peers).
    ``lowlatency``: Zenoh's low-latency transport, with QoS off (it needs both on
    each side of a link; a link to a session without them is an ordinary one)."""
    for flag, endpoints in (("--listen", listen), ("--connect", connect)):
        for e in endpoints:
            if not re.fullmatch(r"[a-z][a-z0-9-]*/\S+", e):
                raise ConfigError(f"{flag} {e}: not an endpoint; give <protocol>/<address>, "
                                  f"e.g. tcp/10.0.0.5:7447 (or tls/..., udp/..., unixsock-stream/<path>)")
    try:
        if zenoh_config is not None:
            if not Path(zenoh_config).is_file():
                raise ConfigError(f"--zenoh-config {zenoh_config}: no such file")
            conf = zenoh.Config.from_file(str(zenoh_config))
        elif os.environ.get("ZENOH_CONFIG"):
            conf = zenoh.Config.from_env()
        else:
            conf = zenoh.Config()
        if mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen or connect:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if int(json.loads(conf.get_json("transport/link/rx/max_message_size"))) == 1 << 30:  # Zenoh.s default
            # dilic never sends a message of more than a chunk: a larger one is junk, and
            # Zenoh would hold up to 1 GiB of its fragments before handing it to us
            conf.insert_json5("transport/link/rx/max_message_size", str(RX_MAX))
        if not _says(zenoh_config, "shared_memory") and json.loads(conf.get_json("transport/shared_memory/enabled")):
            # dilic sends no shared-memory buffers, and each transport with the extension on
            # takes one of a fixed pool of counters: 351 sessions of anyone who may open one
            # (a certificate of no role) used them all, and every later session was refused
            conf.insert_json5("transport/shared_memory/enabled", "false")
        if lowlatency:
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")
    except ConfigError:
        raise
    except Exception as err:  # zenoh raises ZError for bad JSON5 or endpoints
        where = f"--zenoh-config {zenoh_config}" if zenoh_config is not None else "zenoh configuration"
        raise ConfigError(f"{where}: {zenoh_words(err)}") from None
    return conf


def _says(zenoh_config: str | Path | None, setting: str) -> bool:
    """Whether the user's own configuration (the file, else ZENOH_CONFIG's) names ``setting``:
    what it sets is theirs, even where it is Zenoh's default."""
    path = zenoh_config if zenoh_config is not None else os.environ.get("ZENOH_CONFIG")
    try:
        return path is not None and setting in Path(path).read_text()
    except OSError:
        return False


def zenoh_words(err: Exception) -> str:
    """A Zenoh error without its Rust wrapping: the message of a Json5Err, no source
    paths of zenoh's build (``at /root/.cargo/...rs:86``)."""
    text = str(err)
    m = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    if m:
        text = m.group(1)
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", text).strip()


class PublishingLock:
    """A re-entrant lock whose holders' publications go out once let go. :meth:`post`
    queues a part (in the order the lock was held, one queue for every thread); it is
    sent at once when the caller does not hold the lock, else at its outermost release.
    One thread sends at a time, in queue order, and never waits for another: a thread
    that finds another sending leaves its parts to it (a Zenoh callback thread that
    waited there could hold what the sender's put waits on)."""

    def __init__(self, send: Callable[[str, bytes], None]) -> None:
        self._lock = threading.RLock()
        self._local = threading.local()
        self._send = send
        self._queue: collections.deque = collections.deque()
        self._sending = threading.Lock()

    def __enter__(self) -> PublishingLock:
        self._lock.acquire()
        self._local.depth = getattr(self._local, "depth", 0) + 1
        return self

    def __exit__(self, *exc) -> None:
        self._local.depth -= 1
        outer = self._local.depth == 0
        self._lock.release()
        if outer:
            self._flush()

    def held(self) -> bool:
        """Whether this thread holds the lock."""
        return getattr(self._local, "depth", 0) > 0

    def post(self, key: str, part: bytes) -> None:
        self._queue.append((key, part))
        if not self.held():
            self._flush()

    def _flush(self) -> None:
        while self._queue:
            if not self._sending.acquire(blocking=False):
                return  # another thread is sending: it sends these too
            try:
                while True:
                    try:
                        key, part = self._queue.popleft()
                    except IndexError:
                        break
                    self._send(key, part)
            finally:
                self._sending.release()


class ZenohBus(Bus):
    """A :class:`Bus` over one Zenoh session."""

    def __init__(self, conf: zenoh.Config, open_timeout: float = 0.0, delivery: str | None = None) -> None:
        """``open_timeout``: keep trying that long when nothing listens yet (a client
        mode session fails at once if its router is not up). ``delivery``: "direct"
        (handlers run on zenoh's callback thread) or "queue" (callbacks only decode;
        :meth:`poll` runs the handlers in the polling thread); default
        ``$DILIC_DELIVERY``, else direct. docs/benchmarks.md compares them."""
        self.direct = (delivery or os.environ.get("DILIC_DELIVERY") or "direct") == "direct"
        self._listen = json.loads(conf.get_json("listen/endpoints"))
        batch = int(json.loads(conf.get_json("transport/link/tx/batch_size")))
        self.chunk = max(512, min(CHUNK, batch - 1024))  # a chunk and its headers fit in one batch
        self._ids = itertools.count(random.getrandbits(32))  # numbers of chunked messages
        deadline = time.monotonic() + open_timeout
        while True:
            try:
                self.session = zenoh.open(conf)
                break
            except Exception as err:
                if "Address already in use" in str(err):  # waiting would not free it
                    raise TransportError(
                        f"cannot listen on {', '.join(self._listen)}: the address is in use (another process listens "
                        "there, or holds it as its connection's port); give another --listen") from None
                if time.monotonic() >= deadline:
                    raise TransportError(f"could not open a zenoh session: {err}") from None
                time.sleep(0.25)
        self.lock = PublishingLock(self._put)  # held while a handler runs; hold it to touch the services
        self._activity = threading.Event()  # set after each delivery: wakes poll()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()  # queue delivery only
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list = []  # subscribers, queryables, tokens: undeclared on close
        self.refused: Counter[str] = Counter()  # payloads that did not decode, by reason
        self._count_lock = threading.Lock()
        self._pub_lock = threading.Lock()  # declaring a key's publisher
        self._joiners: list[Reassembler] = []  # every subscription's, swept for messages that stopped coming
        self._swept = time.monotonic()
        self._closed = False

    # Bus

    def publish(self, key: str, message: Message) -> None:
        for part in chunks(encode(message), next(self._ids), self.chunk):  # a per-sample state: itself
            self.lock.post(key, part)  # sent in order, once the lock is let go (PublishingLock)

    def _put(self, key: str, part: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            with self._pub_lock:  # two threads may send on a new key at once (outside the bus's lock)
                pub = self._publishers.get(key)
                if pub is None:
                    # express: sent at once, not held back for batching (every message here waits on another)
                    pub = self._publishers[key] = self.session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE, express=True)
        pub.put(part)

    def subscribe(self, pattern: str, handler: Handler, limit: int | None = None) -> None:
        """``limit``: the largest message taken [bytes] (default: its kind's, ``codec.limit``)."""
        bound = (lambda key: limit) if limit is not None else codec.limit
        parts = Reassembler(bound)  # a key's chunked messages, joined
        self._joiners.append(parts)

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            msg = self._decode(key, sample.payload, min(bound(key), PART_MAX), parts, key)
            if msg is not None:
                self._deliver(handler, key, msg)

        self._declared.append(self.session.declare_subscriber(pattern, on_sample))

    def _deliver(self, fn: Callable, key: str, arg: object) -> None:
        if self.direct:
            self._run(fn, key, arg)
        else:
            self._inbox.put((fn, key, arg))
        self._activity.set()

    def _run(self, fn: Callable, key: str, arg: object) -> None:
        with self.lock:
            if self._closed:
                return
            try:
                fn(key, arg)
            except Exception:
                # a handler's bug must not kill zenoh's callback thread silently
                log.exception("handling a message on %s", key)

    def _sweep(self) -> None:
        """Drop the chunked messages whose next part stopped coming (a look a second at most)."""
        now = time.monotonic()
        if now - self._swept >= SWEEP:
            self._swept = now
            for parts in self._joiners:
                stale, parts.expired_sources = parts.sweep(now) + parts.expired_sources, []
                for source in stale:  # counted and logged as any refusal: a report lost this way holds a trial
                    self._refuse(str(source), f"a chunked message whose next part did not come within "
                                              f"{parts.timeout:g} s: dropped")

    def idle(self, timeout: float) -> None:
        self._sweep()
        if self.direct:
            time.sleep(timeout)  # handlers run on their own; waking per message would cost a thread switch each
        else:
            self.poll(timeout)

    def drain(self) -> None:
        if not self.direct:  # direct delivery: handled as it came
            self.poll(0.0)

    def poll(self, timeout: float, batch: int = 256) -> bool:
        """Wait up to ``timeout`` s for a delivery. Direct delivery: handlers ran as
        messages arrived. Queue delivery: run up to ``batch`` of them now (a busy
        stream never keeps the caller's loop, the watchdog and status, from running)."""
        self._sweep()
        got = self._activity.wait(timeout) if timeout > 0 else self._activity.is_set()
        self._activity.clear()
        for _ in range(batch):
            try:
                fn, key, arg = self._inbox.get_nowait()
            except queue.Empty:
                break
            self._run(fn, key, arg)
        else:
            self._activity.set()  # more waiting: the next poll returns at once
        return got

    def close(self) -> None:
        with self.lock:
            if self._closed:
                return
            self._closed = True
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with a broken session
                pass
        for p in self._publishers.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self.session.close()

    def listening(self) -> list[str]:
        """The endpoints this session's configuration listens on."""
        return self._listen

    # request/reply and presence

    def serve(self, pattern: str, respond: Callable[[str, Message | None], Message | None]) -> None:
        """Answer queries on ``pattern`` with ``respond(key, payload)`` (None: no reply);
        a payload that does not decode is counted and the query left unanswered."""
        def on_query(query: zenoh.Query) -> None:
            try:
                key, payload = str(query.key_expr), None
                if query.payload is not None:
                    # a status query carries nothing, a stop a few bytes
                    payload = self._decode(key, query.payload, codec.query_limit(key))
                    if payload is None:
                        return
                msg = respond(key, payload)
                if msg is not None:
                    for part in chunks(encode(msg), next(self._ids), self.chunk):
                        query.reply(query.key_expr, part)
            except Exception:
                log.exception("answering a query on %s", query.key_expr)

        self._declared.append(self.session.declare_queryable(pattern, on_query))

    def request(self, key: str, timeout: float, payload: Message | None = None) -> Message | None:
        """The first valid reply to a query on ``key`` (carrying ``payload``), or None within ``timeout`` s."""
        extra = {} if payload is None else {"payload": encode(payload)}
        bound = codec.limit(key)
        parts = Reassembler(bound)  # a chunked reply, joined per replier
        # consolidation off: the chunks of one reply share its key
        for reply in self.session.get(key, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE, **extra):
            if reply.ok is not None:
                msg = self._decode(key, reply.ok.payload, min(bound, PART_MAX), parts, str(reply.replier_id))
                if msg is not None:
                    return msg
        return None

    def declare_token(self, key: str) -> None:
        """Announce presence on ``key`` until the session closes."""
        self._declared.append(self.session.liveliness().declare_token(key))

    def watch_tokens(self, pattern: str, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(key, alive)`` from the polling thread, for tokens present now and later."""
        def on_sample(sample: zenoh.Sample) -> None:
            self._deliver(on_change, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(pattern, on_sample, history=True))

    # decoding

    def _decode(self, key: str, payload: zenoh.ZBytes, limit: int, parts: Reassembler | None = None,
                source: object = None) -> Message | None:
        """The message, or None: refused (counted), or its chunks still coming. Its size
        is checked against ``limit`` first, from the payload's length: nothing is copied
        or decoded before. Without ``parts`` (a query's payload), a chunk is refused."""
        try:
            codec.check_size(key, len(payload), limit)
            payload = payload.to_bytes()
            if parts is None:
                msg = decode(payload)
                if type(msg) is Chunk:
                    raise ProtocolError("a query's payload is a chunk: a query carries one small message")
                return msg
            return decode_part(payload, parts, source)
        except ProtocolError as err:
            self._refuse(key, str(err))
        except Exception as err:  # decode raises only ProtocolError; this is a bug's safety net
            self._refuse(key, f"malformed message ({type(err).__name__})")
        return None

    def _refuse(self, key: str, reason: str) -> None:
        """Count a refused payload by reason, logged the first time; past :data:`REASONS`
        distinct reasons, the rest count together (a sender can vary a reason at will)."""
        with self._count_lock:
            if reason not in self.refused and len(self.refused) >= REASONS:
                reason = OTHERS
            self.refused[reason] += 1
            first = self.refused[reason] == 1
        if first:
            log.warning("refused a message on %s: %s (counting further ones)", key[:200], reason)


class SessionTokens:
    """In ``dilic router``: a liveliness token (``keys.router_session``) for each
    session the router authenticated, so that the coordinator sees a member's
    credential held by two sessions at once (Zenoh itself accepts any number).
    Link events queue up in a channel; :meth:`poll`, from the router's own loop
    (zenoh's API is not called from its callbacks), declares and undeclares the
    tokens and returns what changed, for the log."""

    def __init__(self, bus: ZenohBus) -> None:
        self._session = bus.session
        self._events = bus.session.info.declare_link_events_listener(zenoh.handlers.FifoChannel(4096), history=True)
        self._links: Counter[tuple[str, str]] = Counter()  # (identity, zid): its open links
        self._tokens: dict[tuple[str, str], zenoh.LivelinessToken] = {}

    def sessions(self, identity: str) -> list[str]:
        return sorted(z for i, z in self._tokens if i == identity)

    def poll(self) -> list[str]:
        changed = []
        while (event := self._events.try_recv()) is not None:
            ident, zid = event.link.auth_identifier, str(event.link.zid)
            if not ident or not keys.IDENTITY.fullmatch(ident):
                continue  # unauthenticated (no access list), or not a name a key can hold
            at = (ident, zid)
            if event.kind == zenoh.SampleKind.PUT:
                self._links[at] += 1
                if at not in self._tokens:
                    self._tokens[at] = self._session.liveliness().declare_token(keys.router_session(ident, zid))
                    changed.append(ident)
            elif self._links[at] > 0:
                self._links[at] -= 1
                if not self._links[at]:
                    del self._links[at]
                    self._tokens.pop(at).undeclare()
                    changed.append(ident)
        return changed

    def close(self) -> None:
        self._events.undeclare()
        for token in self._tokens.values():
            token.undeclare()
        self._tokens.clear()
