"""Where a running team is: a Zenoh session of the test's own beside it, subscribed to
the agents' status messages (each agent sends one every STATUS_PERIOD, 0.5 s), so
that a test acts at a point of a trial it names (wait_at) instead of after a fixed
sleep, and can say afterwards where that was."""

from __future__ import annotations

import re
import threading
import time

from dilic.protocol import keys
from dilic.protocol.messages import Status, TrialStart

ENDPOINT = re.compile(r"coordinator on (\S+?)[,;\s]")


def endpoint_of(log: str) -> str | None:
    """The coordinator's endpoint that `dilic run` prints (``coordinator on tcp/...``), or None yet."""
    m = ENDPOINT.search(log)
    return m.group(1) if m else None


class TeamWatch:
    def __init__(self, endpoint: str, experiment: str = "paper") -> None:
        from dilic.agents.transport.zenoh_bus import ZenohBus, session_config

        self.bus = ZenohBus(session_config(connect=[endpoint]), open_timeout=10.0)
        self.experiment = experiment
        self._lock = threading.Lock()
        self.statuses: dict[int, Status] = {}
        self.history: list[tuple[float, Status]] = []  # (time.monotonic() it came, status)
        self.starts: dict[int, TrialStart] = {}  # the trial starts seen, by iteration (the latest)
        self.bus.subscribe(keys.agent_statuses(experiment), self._on_status)
        self.bus.subscribe(keys.trial_start(experiment), self._on_start)

    def _on_start(self, key: str, msg) -> None:
        if isinstance(msg, TrialStart):
            with self._lock:
                self.starts[msg.iteration] = msg

    def nonce(self, iteration: int) -> int:
        """The nonce of trial ``iteration``'s start, as a member that saw it knows it."""
        with self._lock:
            return self.starts[iteration].nonce

    def _on_status(self, key: str, msg) -> None:
        if isinstance(msg, Status):
            with self._lock:
                self.statuses[msg.agent] = msg
                self.history.append((time.monotonic(), msg))

    def first_after(self, agent: int, t: float, timeout: float) -> Status:
        """The first status of ``agent`` that came after monotonic time ``t`` (waits for it)."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                later = [st for when, st in self.history if when > t and st.agent == agent]
            if later:
                return later[0]
            if time.monotonic() > deadline:
                raise AssertionError(f"no status of agent {agent} came within {timeout} s")
            time.sleep(0.02)

    def status(self, agent: int) -> Status | None:
        with self._lock:
            return self.statuses.get(agent)

    def at(self, iteration: int, sample: int, agents=(1, 2)) -> bool:
        """Every one of ``agents`` runs trial ``iteration`` at ``sample`` or beyond."""
        for i in agents:
            st = self.status(i)
            if st is None or not (st.running and st.iteration == iteration and st.sample >= sample):
                return False
        return True

    def wait_at(self, iteration: int, sample: int, timeout: float, agents=(1, 2)) -> dict[int, Status]:
        """Waits until :meth:`at`; returns the statuses seen then. Fails, saying where the
        team was, when the trial is over or ``timeout`` s pass first."""
        deadline = time.monotonic() + timeout
        while not self.at(iteration, sample, agents):
            seen = {i: self.status(i) for i in agents}
            if any(st is not None and st.iteration > iteration for st in seen.values()):
                raise AssertionError(f"trial {iteration} was over before sample {sample} was seen: {seen}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for trial {iteration} at sample "
                                     f"{sample}; the agents' last statuses: {seen}")
            time.sleep(0.02)
        return {i: self.status(i) for i in agents}

    def wait_routed(self, timeout: float) -> None:
        """Until the coordinator answers a status query: it has then taken this session's
        subscriptions too (declared before the query, on the same link), so that what it
        publishes from now on comes here. A query sent before the routes are up finds no
        one and ends at once, without an answer."""
        deadline = time.monotonic() + timeout
        while not any(r.ok for r in self.bus.session.get(keys.team_status(self.experiment), timeout=1.0)):
            if time.monotonic() > deadline:
                raise AssertionError(f"no coordinator answered a status query within {timeout} s")
            time.sleep(0.05)

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> TeamWatch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
