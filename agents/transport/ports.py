"""Free TCP ports on loopback for the endpoints a command or a test makes up.

A port the kernel hands out for ``bind(("127.0.0.1", 0))`` lies in its ephemeral
range, the same range its outgoing connections take their local ports from: a
port chosen that way and listened on a second later by another process may by
then be an agent's connection to its coordinator, and that process cannot listen
(zenoh: "Address already in use"). So the ports come from below that range,
checked free, unless the range leaves no room below it.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

_LOWEST = 10_000  # below the ephemeral range, above the usual services


def _ephemeral() -> tuple[int, int]:
    try:
        low, high = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_port() -> int:
    """A TCP port nothing listens on at 127.0.0.1 now, outside the ephemeral range
    where there is room for it."""
    low, _ = _ephemeral()
    if low - _LOWEST >= 1000:
        for _ in range(200):
            port = random.randrange(_LOWEST, low)
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return port
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_ports(n: int) -> list[int]:
    """``n`` ports as :func:`free_port` gives them, no two the same (each is checked free
    and let go at once, so two calls may draw one port: a run of three that did listened
    twice on it, and its second listener failed with "address in use")."""
    ports: list[int] = []
    while len(ports) < n:
        port = free_port()
        if port not in ports:
            ports.append(port)
    return ports
