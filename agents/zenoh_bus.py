"""The Zenoh bus: the only module of dilic that imports zenoh.

Each process opens one session. Subscriber callbacks run on zenoh's threads;
they only decode and enqueue, and :meth:`ZenohBus.poll` hands the messages to
the service's handlers in the polling thread, one at a time, as the in-memory
bus does. A payload that does not decode is counted and logged once per reason,
never handed on.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from dilic.protocol.codec import decode, encode
from dilic.protocol.messages import Message

from .bus import Bus, Handler
from .errors import ConfigError, DilicError, ProtocolError, TransportError

log = logging.getLogger(__name__)


def session_config(
    *, zenoh_config: str | Path | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
    mode: str | None = None,
) -> zenoh.Config:
    """A session configuration: from a JSON5 file, else ``ZENOH_CONFIG``, else the
    defaults; ``listen``/``connect`` endpoints are added on top, and with explicit
    endpoints multicast scouting is turned off (teams name their peers)."""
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
    except ConfigError:
        raise
    except Exception as err:  # zenoh raises ZError for bad JSON5 or endpoints
        raise ConfigError(f"zenoh configuration: {err}") from None
    return conf


class ZenohBus(Bus):
    """A :class:`Bus` over one Zenoh session."""

    def __init__(self, conf: zenoh.Config, open_timeout: float = 0.0) -> None:
        """``open_timeout``: keep trying that long when nothing listens yet (a client
        mode session fails at once if its router is not up)."""
        deadline = time.monotonic() + open_timeout
        while True:
            try:
                self.session = zenoh.open(conf)
                break
            except Exception as err:
                if time.monotonic() >= deadline:
                    raise TransportError(f"could not open a zenoh session: {err}") from None
                time.sleep(0.25)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._held: tuple | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list = []  # subscribers, queryables, tokens: undeclared on close
        self.refused: Counter[str] = Counter()  # payloads that did not decode, by reason
        self._lock = threading.Lock()
        self._closed = False

    # Bus

    def publish(self, key: str, message: Message) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        pub.put(encode(message))

    def subscribe(self, pattern: str, handler: Handler) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            msg = self._decode(str(sample.key_expr), sample.payload.to_bytes())
            if msg is not None:
                self._inbox.put((handler, str(sample.key_expr), msg))

        self._declared.append(self.session.declare_subscriber(pattern, on_sample))

    def poll(self, timeout: float, batch: int = 256) -> bool:
        """Deliver up to ``batch`` messages: a busy stream never keeps the caller's
        loop (watchdog, status) from running."""
        item, self._held = self._held, None
        if item is None:
            try:
                item = self._inbox.get(timeout=max(timeout, 0.0)) if timeout > 0 else self._inbox.get_nowait()
            except queue.Empty:
                return False
        for _ in range(batch):
            handler, key, msg = item
            handler(key, msg)
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return True
        self._held = item  # taken but not delivered: first in line at the next poll
        return True

    def close(self) -> None:
        with self._lock:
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

    # request/reply and presence

    def serve(self, pattern: str, respond: Callable[[str], Message | None]) -> None:
        """Answer queries on ``pattern`` with ``respond(key)`` (None: no reply)."""
        def on_query(query: zenoh.Query) -> None:
            try:
                msg = respond(str(query.key_expr))
                if msg is not None:
                    query.reply(query.key_expr, encode(msg))
            except Exception:
                log.exception("answering a query on %s", query.key_expr)

        self._declared.append(self.session.declare_queryable(pattern, on_query))

    def request(self, key: str, timeout: float) -> Message | None:
        """The first valid reply to a query on ``key``, or None within ``timeout`` s."""
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                msg = self._decode(key, reply.ok.payload.to_bytes())
                if msg is not None:
                    return msg
        return None

    def declare_token(self, key: str) -> None:
        """Announce presence on ``key`` until the session closes."""
        self._declared.append(self.session.liveliness().declare_token(key))

    def watch_tokens(self, pattern: str, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(key, alive)`` from the polling thread, for tokens present now and later."""
        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self._inbox.put((lambda k, a: on_change(k, a), str(sample.key_expr), alive))

        self._declared.append(self.session.liveliness().declare_subscriber(pattern, on_sample, history=True))

    def tokens(self, pattern: str, timeout: float = 1.0) -> list[str]:
        """Keys of the tokens alive now."""
        return sorted({str(r.ok.key_expr) for r in self.session.liveliness().get(pattern, timeout=timeout)
                       if r.ok is not None})

    # decoding

    def _decode(self, key: str, payload: bytes) -> Message | None:
        try:
            return decode(payload)
        except ProtocolError as err:
            reason = str(err)
            with self._lock:
                self.refused[reason] += 1
                first = self.refused[reason] == 1
            if first:
                log.warning("refused a message on %s: %s (counting further ones)", key, reason)
            return None
        except DilicError:
            raise
