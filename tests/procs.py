"""Helpers for tests that start real processes: deadlines, free ports, clean-up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from dilic.agents.transport.ports import free_port, free_ports  # noqa: F401 (the tests take their ports from here)


def wait_until(cond: Callable[[], bool], timeout: float, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def read_line(p: subprocess.Popen, timeout: float, what: str) -> str:
    """The next line ``p`` prints on its stdout (a text pipe), waiting at most ``timeout`` s."""
    import select

    if not select.select([p.stdout], [], [], timeout)[0]:
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")
    return p.stdout.readline()


class Procs:
    """Starts `dilic ...` processes and always ends them (and their children)."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, *args: str, name: str, prefix: list[str] | None = None,
              program: list[str] | None = None) -> subprocess.Popen:
        """``dilic ARGS`` in a new session (``prefix`` runs it elsewhere, e.g. in a namespace;
        ``program``: another command line in place of ``dilic``'s, e.g. a test's wrapper of it)."""
        log = self.logdir / f"{name}.log"
        f = open(log, "w")
        cmd = [*(prefix or []), *(program or [sys.executable, "-m", "dilic.cli.main"]), *args]
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True,
                             env={**os.environ, "COLUMNS": "200", "XDG_STATE_HOME": str(self.logdir / "state")})
        f.close()
        self.procs.append((p, log))
        return p

    def started(self, name: str) -> list[subprocess.Popen]:
        """The processes started with a name beginning with ``name``."""
        return [q for q, log in self.procs if log.stem.startswith(name)]

    def log(self, p: subprocess.Popen) -> str:
        return next(log for q, log in self.procs if q is p).read_text()

    def wait(self, p: subprocess.Popen, timeout: float) -> int:
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"process {p.args} still running after {timeout} s:\n{self.log(p)}") from None

    def close(self) -> None:
        for p, _ in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5
        for p, _ in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        # nothing we started may outlive the test, including grandchildren
        for p, _ in self.procs:
            try:
                os.killpg(p.pid, 0)
            except ProcessLookupError:
                continue
            os.killpg(p.pid, signal.SIGKILL)
