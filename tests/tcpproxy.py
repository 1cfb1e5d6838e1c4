"""A fault-injecting TCP proxy for tests: delay with jitter, stalls, partitions.

Bytes are forwarded in order in both directions; each chunk is held for
``delay +- jitter`` seconds (never overtaking the chunk before it). While
``paused``, nothing is forwarded (a stall or a partition: TCP would retransmit
once the path is back, so the bytes are kept and delivered afterwards).
"""

from __future__ import annotations

import random
import socket
import threading
import time
from collections import deque


class Proxy:
    def __init__(self, upstream: tuple[str, int], delay: float = 0.0, jitter: float = 0.0, seed: int = 0) -> None:
        self.upstream, self.delay, self.jitter = upstream, delay, jitter
        self.rng = random.Random(seed)
        self.paused = threading.Event()  # set: forward nothing
        self._stop = threading.Event()
        self._sock = socket.socket()
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(16)
        self._sock.settimeout(0.2)
        self.port = self._sock.getsockname()[1]
        self._threads: list[threading.Thread] = []
        self._conns: list[socket.socket] = []
        self.forwarded = 0
        self._spawn(self._accept)

    def _spawn(self, fn, *args) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        t.start()
        self._threads.append(t)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                down, _ = self._sock.accept()
            except OSError:
                continue
            try:
                up = socket.create_connection(self.upstream, timeout=2.0)
                up.settimeout(None)
            except OSError:  # nothing listens upstream yet: the client will try again
                down.close()
                continue
            for s in (down, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._conns.append(s)
            self._spawn(self._pump, down, up)
            self._spawn(self._pump, up, down)

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        queue: deque[tuple[float, bytes]] = deque()
        cond = threading.Condition()
        closed = threading.Event()

        def send() -> None:
            while not self._stop.is_set():
                with cond:
                    while not queue and not closed.is_set():
                        cond.wait(0.1)
                    if not queue:
                        return
                    due, data = queue[0]
                now = time.monotonic()
                if self.paused.is_set() or now < due:
                    time.sleep(0.0005 if not self.paused.is_set() else 0.01)
                    continue
                with cond:
                    queue.popleft()
                try:
                    dst.sendall(data)
                    self.forwarded += len(data)
                except OSError:
                    return

        self._spawn(send)
        last = 0.0
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except OSError:
                break
            if not data:
                break
            hold = max(0.0, self.delay + self.rng.uniform(-self.jitter, self.jitter))
            last = max(last, time.monotonic() + hold)  # in order: never before the previous chunk
            with cond:
                queue.append((last, data))
                cond.notify()
        closed.set()

    def close(self) -> None:
        self._stop.set()
        self._sock.close()
        for s in self._conns:
            try:
                s.close()
            except OSError:
                pass
