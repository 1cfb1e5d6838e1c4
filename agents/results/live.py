"""A live Foxglove WebSocket server of a running team (``--foxglove PORT``).

It is a subscriber of its own on ``dilic/<experiment>/**``, like the recorder, and
publishes the same channels as a recording (one per key, JSON, the same schema
names and JSON schemas, and with the experiment the same times): Foxglove
connects to ``ws://HOST:PORT`` and plots q, q', tau_l or gamma_hat of any agent
while the team runs.

- Every channel of the team is advertised when the server starts, before the
  first trial: a client that connected before it gets every message, the first
  trial's start and first states too (a channel made at its first message would
  lose that message, since no client can have subscribed to it yet). With the
  experiment the server knows the agents; without it an agent's channels are
  made at its first message, its first hello before the first trial.
- With the experiment, messages carry the team's simulated time (as in a
  recording: :class:`~dilic.agents.results.recording.SimulatedTime`), states their
  trial time ``t``, and the server declares Foxglove's ``time`` capability and
  sends that time as the current time. Without it, the times are this host's clock
  when a message came.
- Clients speak either subprotocol: ``foxglove.websocket.v1``, the ws-protocol
  specification's (the reference client ``@foxglove/ws-protocol``, Lichtblick),
  or ``foxglove.sdk.v1``, the ``foxglove-sdk`` server's. That server (Foxglove's
  own implementation of the protocol, which serves the channels) accepts only
  the second; a small front on PORT relays every connection to it and answers
  each client in the subprotocol it asked for (what this server sends is the same
  in both).
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time

from dilic.protocol import keys
from dilic.protocol.messages import AgentState, Message

from ..config.experiment import Experiment
from ..errors import DilicError
from ..transport.bus import Bus
from .recording import SimulatedTime, recorded_json, recorded_schema, schema_name

SPEC_PROTOCOL = "foxglove.websocket.v1"  # the ws-protocol specification's subprotocol
SDK_PROTOCOL = "foxglove.sdk.v1"  # the only one foxglove-sdk's server accepts
TIME_PERIOD = 0.05  # [s] of wall time between two broadcasts of the current simulated time
# messages queued per client before the SDK drops its oldest (its default: 1024): a team in
# lock-step sends states faster than real time, thousands a second, in bursts
BACKLOG = 16384


def team_keys(name: str, ids: list[int]) -> dict[str, str]:
    """Every key the team publishes on (its queries excluded) -> its message kind."""
    out = {keys.trial_start(name): "trial_start", keys.trial_stop(name): "trial_stop",
           keys.trial_end(name): "trial_end", keys.end(name): "end"}
    for i in ids:
        out.update(agent_keys(name, i))
    return out


def agent_keys(name: str, i: int) -> dict[str, str]:
    return {keys.agent_hello(name, i): "hello", keys.agent_state(name, i): "state",
            keys.agent_halted(name, i): "halted", keys.agent_report(name, i): "report",
            keys.agent_status(name, i): "status"}


class FoxgloveServer:
    """Serves every message under ``dilic/<name>/`` that ``bus`` delivers, on ``host:port``
    (0: a free port, then :attr:`port`); ``experiment``: the run's, for its agents and dt."""

    def __init__(self, port: int, name: str, bus: Bus, host: str = "127.0.0.1",
                 experiment: Experiment | None = None) -> None:
        try:
            import foxglove
        except ImportError:
            raise DilicError("--foxglove needs the foxglove-sdk package: pip install foxglove-sdk "
                             "(make install brings it)") from None
        self._foxglove, self.name = foxglove, name
        self.clock = None if experiment is None else SimulatedTime(experiment.dt, experiment.samples)
        self.context = foxglove.Context()
        self.subscriptions: set[tuple[int, int]] = set()  # (client, channel) subscribed now
        try:
            self.server = foxglove.start_server(
                name=f"dilic/{name}", host="127.0.0.1", port=0, context=self.context,
                capabilities=[foxglove.Capability.Time] if self.clock is not None else None,
                server_listener=_Subscriptions(self.subscriptions), message_backlog_size=BACKLOG)
        except Exception as err:  # the SDK raises its own error types
            raise DilicError(f"--foxglove {port}: cannot start the server ({err})") from None
        try:
            self.front = SubprotocolFront(host, port, self.server.port)
        except BaseException:
            self.server.stop()
            raise
        self.port = self.front.port
        self.messages = 0
        self._channels: dict[str, object] = {}  # key -> its channel
        self._time_sent = 0.0  # wall time of the last broadcast of the simulated time
        self._advertise(team_keys(name, [a.id for a in experiment.agents] if experiment is not None else []))
        bus.subscribe(f"dilic/{name}/**", self._on_message)

    def _advertise(self, channels: dict[str, str]) -> None:
        for key, kind in channels.items():
            if key not in self._channels:
                schema = self._foxglove.Schema(name=schema_name(kind), encoding="jsonschema",
                                               data=json.dumps(recorded_schema(kind)).encode())
                self._channels[key] = self._foxglove.Channel(key, schema=schema, message_encoding="json",
                                                             context=self.context)

    def _on_message(self, key: str, msg: Message) -> None:
        channel = self._channels.get(key)
        if channel is None:
            agent = keys.agent_id(key)
            if agent is not None:  # an agent the server was not told of: all its channels at once
                self._advertise(agent_keys(self.name, agent))
            self._advertise({key: msg.kind})
            channel = self._channels[key]
        now = time.time_ns() if self.clock is None else self.clock.of(msg)
        channel.log(recorded_json(msg, self.clock), log_time=now)
        self.front.logged()
        self.messages += 1
        if self.clock is not None:
            wall = time.monotonic()
            if not isinstance(msg, AgentState) or wall - self._time_sent >= TIME_PERIOD:
                self._time_sent = wall
                self.server.broadcast_time(self.clock.now)

    def close(self, linger: float = 2.0) -> None:
        """Stop serving, once what was logged has gone out to the connected clients (the
        experiment's end is logged just before, and may still be on its way to the
        server's subscriber): while a client is connected, until the front relayed
        nothing for 0.2 s, at most ``linger`` s. The SDK's server closes its
        connections, then the front ends."""
        try:
            self.front.logged()  # quiet from now on: what is still on its way has time to come
            self.front.wait_quiet(0.2, linger)
            self.server.stop()
        finally:
            self.front.close()


class _Subscriptions:
    """The SDK server's listener: which client is subscribed to which channel."""

    def __init__(self, into: set[tuple[int, int]]) -> None:
        self.into = into

    def on_subscribe(self, client, channel) -> None:
        self.into.add((client.id, channel.id))

    def on_unsubscribe(self, client, channel) -> None:
        self.into.discard((client.id, channel.id))


class SubprotocolFront:
    """Accepts WebSocket clients on ``host:port`` and relays each connection to the SDK's
    server on ``127.0.0.1:backend``. A client that offers ``foxglove.websocket.v1`` (and
    not ``foxglove.sdk.v1``) is passed on as asking for ``foxglove.sdk.v1``, and the
    server's answer is turned back into its own; after the handshake the bytes are
    relayed as they are. Runs its own event loop in a thread."""

    HEAD_LIMIT = 64 * 1024  # bytes of an HTTP request or response head

    def __init__(self, host: str, port: int, backend: int) -> None:
        try:
            self._sock = socket.create_server((host, port), reuse_port=False)
        except OSError as err:
            raise DilicError(f"--foxglove {port}: cannot serve on {host}:{port} ({err.strerror})") from None
        self.port = self._sock.getsockname()[1]
        self.backend = backend
        self.clients = 0  # connections open now
        self._last = time.monotonic()  # the last bytes relayed to a client, or the last message logged
        self._loop = asyncio.new_event_loop()
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-front", daemon=True)
        self._thread.start()
        self._started.wait(5.0)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def start() -> None:
            self._server = await asyncio.start_server(self._serve, sock=self._sock, limit=self.HEAD_LIMIT)
            self._started.set()

        self._loop.run_until_complete(start())
        try:
            self._loop.run_forever()
        finally:
            self._loop.run_until_complete(self._loop.shutdown_asyncgens())
            self._loop.close()

    def logged(self) -> None:
        self._last = time.monotonic()

    def wait_quiet(self, quiet: float, limit: float) -> None:
        """Return once nothing was relayed to a client for ``quiet`` s (or no client is
        connected, or ``limit`` s passed)."""
        deadline = time.monotonic() + limit
        while self.clients and time.monotonic() < deadline and time.monotonic() - self._last < quiet:
            time.sleep(0.02)

    def close(self, wait: float = 1.0) -> None:
        """Stop accepting; give the open connections ``wait`` s to end (their server closed
        them), then cut them."""
        if self._loop.is_closed():
            return

        async def stop() -> None:
            self._server.close()
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            _, pending = await asyncio.wait(tasks, timeout=wait) if tasks else ((), ())
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)

        try:
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(wait + 5.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)

    async def _serve(self, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
        self.clients += 1
        server_w = None
        try:
            head = await asyncio.wait_for(client_r.readuntil(b"\r\n\r\n"), 10.0)
            head, answer = _ask_sdk_protocol(head)
            server_r, server_w = await asyncio.open_connection("127.0.0.1", self.backend, limit=self.HEAD_LIMIT)
            server_w.write(head)
            reply = await asyncio.wait_for(server_r.readuntil(b"\r\n\r\n"), 10.0)
            if answer is not None:
                reply = _answer_protocol(reply, answer)
            client_w.write(reply)
            await client_w.drain()
            await asyncio.gather(self._pump(client_r, server_w, False), self._pump(server_r, client_w, True))
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError):
            pass  # a client that went away or never spoke HTTP: its connection ends
        except asyncio.CancelledError:
            pass  # the front closes: the connection is cut
        finally:
            self.clients -= 1
            for w in (client_w, server_w):
                if w is not None:
                    w.close()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, to_client: bool) -> None:
        try:
            while data := await reader.read(65536):
                writer.write(data)
                await writer.drain()  # a slow client holds the SDK's queue, which drops its oldest data
                if to_client:
                    self._last = time.monotonic()
        finally:
            writer.close()


def _headers(head: bytes) -> list[bytes]:
    return head[:-4].split(b"\r\n")


def _ask_sdk_protocol(head: bytes) -> tuple[bytes, str | None]:
    """A client's request head, asking for the SDK's subprotocol if it offered the
    specification's (and the protocol to answer it with), else unchanged (None)."""
    lines = _headers(head)
    for n, line in enumerate(lines[1:], 1):
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"sec-websocket-protocol":
            offered = [p.strip().decode("latin-1") for p in value.split(b",")]
            if SDK_PROTOCOL not in offered and SPEC_PROTOCOL in offered:
                lines[n] = b"Sec-WebSocket-Protocol: " + SDK_PROTOCOL.encode()
                return b"\r\n".join(lines) + b"\r\n\r\n", SPEC_PROTOCOL
    return head, None


def _answer_protocol(head: bytes, protocol: str) -> bytes:
    """The server's response head, answering ``protocol`` instead of the SDK's."""
    lines = _headers(head)
    for n, line in enumerate(lines[1:], 1):
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"sec-websocket-protocol" and value.strip() == SDK_PROTOCOL.encode():
            lines[n] = b"Sec-WebSocket-Protocol: " + protocol.encode()
    return b"\r\n".join(lines) + b"\r\n\r\n"
