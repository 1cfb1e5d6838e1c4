"""A live Foxglove WebSocket server of a running team (``--foxglove PORT``).

It is a subscriber of its own on ``dilic/<experiment>/**``, like the recorder, and
publishes the same channels as a recording (one per key, JSON, with a JSON schema
per message kind): Foxglove connects to ``ws://HOST:PORT`` and plots q, q', tau_l
or gamma_hat of any agent while the team runs. The ``foxglove-sdk`` package
serves the protocol (Foxglove's own implementation of its WebSocket protocol).
"""

from __future__ import annotations

import json
import time

from dilic.protocol.messages import KINDS, Message

from ..errors import DilicError
from ..transport.bus import Bus
from .recording import schema_of, to_json


class FoxgloveServer:
    """Serves every message under ``dilic/<name>/`` that ``bus`` delivers, on ``host:port``."""

    def __init__(self, port: int, name: str, bus: Bus, host: str = "127.0.0.1") -> None:
        try:
            import foxglove
        except ImportError:
            raise DilicError("--foxglove needs the foxglove-sdk package: pip install foxglove-sdk "
                             "(make install brings it)") from None
        self._foxglove = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"dilic/{name}", host=host, port=port, context=self.context)
        except Exception as err:  # the SDK raises its own error for a port in use
            raise DilicError(f"--foxglove {port}: cannot serve on {host}:{port} ({err})") from None
        self.port = self.server.port
        self.messages = 0
        self._channels: dict[str, object] = {}
        bus.subscribe(f"dilic/{name}/**", self._on_message)

    def _on_message(self, key: str, msg: Message) -> None:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = self._foxglove.Channel(
                key, schema=schema_of(KINDS[msg.kind]), message_encoding="json", context=self.context)
        channel.log(json.dumps(to_json(msg)).encode(), log_time=time.time_ns())
        self.messages += 1

    def close(self) -> None:
        self.server.stop()
