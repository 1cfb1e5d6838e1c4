"""The one seam between the services and a transport.

A service subscribes handlers to key expressions and publishes messages; the
transport calls the handlers from :meth:`Bus.poll`, in the thread that polls, one
message at a time. The in-memory bus here runs a whole team in one process; the
Zenoh bus (``dilic.agents.transport.zenoh_bus``) runs each service in its own.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

from dilic.protocol.messages import Message

Handler = Callable[[str, Message], None]
Responder = Callable[[str, "Message | None"], "Message | None"]


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match of a key against a pattern whose chunks may be ``*`` (one chunk)
    or ``**`` (any number of chunks, none included)."""
    p, k = pattern.split("/"), key.split("/")
    if "**" not in p:
        return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))

    def match(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        return j < len(k) and p[i] in ("*", k[j]) and match(i + 1, j + 1)

    return match(0, 0)


class Bus(ABC):
    refused: Counter[str]  # payloads that did not decode, by reason (none in memory)
    # Held while a handler runs; a process's own loop holds it to touch the services.
    lock: AbstractContextManager = nullcontext()

    @abstractmethod
    def publish(self, key: str, message: Message) -> None:
        """Send ``message`` on ``key`` to every subscriber (none may be listening)."""

    @abstractmethod
    def subscribe(self, pattern: str, handler: Handler, limit: int | None = None) -> None:
        """Call ``handler(key, message)`` for every message on a key matching ``pattern``.
        ``limit``: a transport refuses, undecoded, a message of more bytes than that
        (None: the bound of its kind, ``protocol.codec.limit``)."""

    @abstractmethod
    def poll(self, timeout: float) -> bool:
        """Deliver pending messages, waiting up to ``timeout`` s for the first; True if any."""

    @abstractmethod
    def serve(self, pattern: str, respond: Responder) -> None:
        """Answer requests on keys matching ``pattern`` with ``respond(key, payload)``
        (``payload``: the message the request carried, or None; an answer of None: no answer)."""

    @abstractmethod
    def request(self, key: str, timeout: float, payload: Message | None = None) -> Message | None:
        """The answer to a request on ``key`` (carrying ``payload``), or None if none came within ``timeout`` s."""

    @abstractmethod
    def declare_token(self, key: str) -> None:
        """Announce this process's presence on ``key`` until the bus closes."""

    @abstractmethod
    def watch_tokens(self, pattern: str, on_change: Callable[[str, bool], None]) -> None:
        """Call ``on_change(key, alive)`` from :meth:`poll` for every token matching
        ``pattern`` that is present now or appears or disappears later."""

    def idle(self, timeout: float) -> None:
        """Let up to ``timeout`` s pass while messages are handled (a loop that has
        no condition to wait for: it need not wake for every message)."""
        self.poll(timeout)

    def drain(self) -> None:
        """Handle what has arrived, without waiting."""
        self.poll(0.0)

    def run_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Poll until ``done()`` or ``timeout`` s pass; returns ``done()``."""
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self.poll(min(left, 0.1))
        return done()

    def close(self) -> None:
        """Release the transport."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InMemoryBus(Bus):
    """Every service in one process and one thread; delivery in publish order.

    ``log``, when a list, records every (key, message) published: tests use it to
    see exactly what crossed the bus.
    """

    def __init__(self, log: list[tuple[str, Message]] | None = None) -> None:
        self._subs: list[tuple[str, Handler]] = []
        self._routes: dict[str, list[Handler]] = {}  # key -> handlers, filled on first use
        self._queue: deque[tuple[Callable, str, object]] = deque()
        self._responders: list[tuple[str, Responder]] = []
        self._tokens: set[str] = set()
        self._watchers: list[tuple[str, Callable[[str, bool], None]]] = []
        self.log = log
        self.refused = Counter()

    def publish(self, key: str, message: Message) -> None:
        if self.log is not None:
            self.log.append((key, message))
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = [h for p, h in self._subs if key_matches(p, key)]
        for h in route:
            self._queue.append((h, key, message))

    def subscribe(self, pattern: str, handler: Handler, limit: int | None = None) -> None:
        self._subs.append((pattern, handler))
        self._routes.clear()

    def poll(self, timeout: float = 0.0) -> bool:
        """Deliver until the queue is empty (handlers may publish more); never waits."""
        q = self._queue
        delivered = bool(q)
        while q:
            h, key, msg = q.popleft()
            h(key, msg)
        return delivered

    def serve(self, pattern: str, respond: Responder) -> None:
        self._responders.append((pattern, respond))

    def request(self, key: str, timeout: float = 0.0, payload: Message | None = None) -> Message | None:
        for pattern, respond in self._responders:
            if key_matches(pattern, key):
                msg = respond(key, payload)
                if msg is not None:
                    if self.log is not None:
                        self.log.append((key, msg))
                    return msg
        return None

    def declare_token(self, key: str) -> None:
        self._tokens.add(key)
        for pattern, fn in self._watchers:
            if key_matches(pattern, key):
                self._queue.append((fn, key, True))

    def watch_tokens(self, pattern: str, on_change: Callable[[str, bool], None]) -> None:
        self._watchers.append((pattern, on_change))
        for key in sorted(self._tokens):
            if key_matches(pattern, key):
                self._queue.append((on_change, key, True))


SESSION_NOTE = 10.0  # s between warnings of one credential's sessions (a flood changes them hundreds of times)


class SessionNotes:
    """Warnings of the sessions a credential holds at the router, for the coordinator's
    log and `dilic router`'s: at most one per ``every`` s for each credential (a flood of
    sessions changes the count hundreds of times), the Zenoh ids cut to the first four."""

    def __init__(self, every: float = SESSION_NOTE) -> None:
        self.every = every
        self._at: dict[str, float] = {}  # identity: when its sessions were last warned of

    def due(self, who: str) -> bool:
        """Whether a warning of ``who``'s sessions may be given now (it is then counted as given)."""
        now = time.monotonic()
        if now - self._at.get(who, -math.inf) < self.every:
            return False
        self._at[who] = now
        return True

    def clear(self, who: str) -> None:
        """``who`` is back to what needs no warning: its next warning comes at once."""
        self._at.pop(who, None)

    @staticmethod
    def zids(held) -> str:
        held = sorted(held)
        return ", ".join(held[:4]) + (f", and {len(held) - 4} more" if len(held) > 4 else "")
