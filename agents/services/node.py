"""Agent and coordinator as long-running processes over a networked bus.

The services are the same as in the in-process simulation; this module adds
what a network needs: fetching the configuration slice from the coordinator,
a hello handshake so that no state is put before the neighbour's subscriber is
known, presence tokens, a watchdog on the per-sample wait, ``dilic stop`` and
``dilic status``. Nothing here imports a transport: the caller passes the bus.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from dilic.protocol import access, keys
from dilic.protocol.messages import ClockReading, End, Hello, Message, Pace, Status, StopRequest, TeamStatus, TrialLine

from ..transport import realtime

from ..config.experiment import Experiment
from ..core.pacing import DEFAULT_HOLD
from ..errors import DilicError
from ..results.folder import ResultsWriter, early_ends
from ..results.storage import state_folder
from ..transport.bus import Bus, SessionNotes
from .coordinator import Coordinator, TrialResult
from .service import AgentService, fetch_config

log = logging.getLogger(__name__)

HELLO_PERIOD = 0.05  # s between hellos while the handshake runs
DEFAULT_WATCHDOG = 1.0  # s without a steppable sample before a trial is ended
STATUS_PERIOD = 0.5  # s between an agent's status messages
HISTORY = 30  # trials a team status carries (dilic watch draws them)
IDLE = 0.02  # s an agent's loop sleeps between trials (a paced trial's t0 is START_LEAD after its start is sent)
START_LEAD = 0.25  # s from a paced trial's start message to its t0 (8 agents on 2 cores need more than 0.1)
DEFAULT_SPIN = 100e-6  # s of a paced sleep waited out awake (a wake-up from sleep is late by tens of us)
# s an agent's session stays open after the experiment's end: Zenoh drops what a
# link has not sent yet when its session closes, and a subscriber slower than the
# team (a recorder, `dilic ros2` under load) may still be owed the agent's last states
# and report (tests/test_ros2_bridge.py lost them under load without it)
LINGER = 1.0
OFFSET_WARN = 1e-3  # s of clock offset from the coordinator that an agent warns of


class Handshake:
    """Hellos with the neighbours: complete when every neighbour has been heard
    and has said it heard this agent."""

    def __init__(self, svc: AgentService, bus: Bus) -> None:
        self.svc, self.bus = svc, bus
        self.heard: set[int] = set()  # neighbours heard
        self.heard_me: set[int] = set()  # neighbours that said they heard this agent
        self._key = keys.agent_hello(svc.experiment, svc.id)
        self._next = 0.0
        self._joined_after = svc.last_iteration  # a restarted agent resumes after its checkpoint's trial
        for j in svc.tables.neighbours:
            bus.subscribe(keys.agent_hello(svc.experiment, j), self._on_hello)

    @property
    def complete(self) -> bool:
        ids = self.svc.neighbour_ids
        return self.heard >= ids and self.heard_me >= ids

    def say(self) -> None:
        self.bus.publish(self._key, Hello(experiment=self.svc.experiment, agent=self.svc.id, heard=sorted(self.heard)))

    def tick(self, now: float) -> None:
        """Say hello every HELLO_PERIOD until this process's first trial starts."""
        if self.svc.last_iteration == self._joined_after and self.svc.trial is None and now >= self._next:
            self._next = now + HELLO_PERIOD
            self.say()

    def _on_hello(self, key: str, msg: Message) -> None:
        j = keys.agent_id(key)
        if not isinstance(msg, Hello) or msg.agent != j or j not in self.svc.neighbour_ids \
                or msg.experiment != self.svc.experiment:
            self.svc._drop("a hello whose agent or experiment does not match its key")
            return
        new = j not in self.heard
        self.heard.add(j)
        if self.svc.id in msg.heard:
            self.heard_me.add(j)
        elif not new or self.svc.last_iteration > self._joined_after or self.svc.trial:
            # a neighbour (perhaps restarted) has not heard us yet: answer at once
            self.say()


def default_checkpoint(experiment: str, agent: int) -> Path:
    """Where an agent keeps its learned profiles unless told: the user's state folder."""
    return state_folder() / experiment / f"agent-{agent}.npz"


def clock_offset(bus: Bus, experiment: str, tries: int = 5) -> tuple[float, float] | None:
    """This host's clock minus the coordinator's, and its uncertainty (half the
    shortest of ``tries`` round trips) [s]; None if the coordinator did not answer."""
    best = None
    for _ in range(tries):
        t1 = time.time()
        msg = _locked(bus, bus.request, keys.clock(experiment), 1.0, ClockReading(experiment=experiment))
        t2 = time.time()
        if isinstance(msg, ClockReading) and (best is None or t2 - t1 < 2 * best[1]):
            best = ((t1 + t2) / 2 - msg.time, (t2 - t1) / 2)
    return best


def run_agent(
    *, agent: int, experiment: str, bus: Bus, checkpoint: Path | None = None,
    stop: threading.Event | None = None, join_timeout: float = 60.0, watchdog: float = DEFAULT_WATCHDOG,
    spin: float = DEFAULT_SPIN,
) -> AgentService | None:
    """Serve as agent ``agent`` until the coordinator ends the experiment or ``stop`` is set
    (None: stopped before the coordinator answered). ``spin``: the end of each sleep
    to a paced sample's time that is waited out awake."""
    stop = stop or threading.Event()
    # A second process with a live id is refused by the coordinator (fetch_config raises).
    deadline = time.monotonic() + join_timeout
    config = None
    while config is None:
        config = _locked(bus, fetch_config, bus, experiment, agent, 1.0)
        if config is None and stop.is_set():
            return None
        if config is None and time.monotonic() > deadline:
            raise DilicError(
                f"agent {agent}: no coordinator of experiment '{experiment}' answered within {join_timeout:g} s; "
                "start `dilic coordinator` and check the endpoints (--connect/--listen) and the experiment name"
            )
    with bus.lock:
        svc = AgentService(config=config, bus=bus, checkpoint=checkpoint)
    log.info("agent %d: configured (%d neighbours%s)", agent, len(svc.neighbour_ids), ", leader" if svc.leader else "")
    # the arm to the first trial's start, before the team can start it (no trial runs
    # before this agent's token is up; a robot behind ROS 2 moves there)
    svc.stepper.prepare()
    offset = clock_offset(bus, experiment)
    if offset is not None:
        svc.clock_offset, error = offset
        say = (f"agent {agent}: this host's clock is {svc.clock_offset * 1e3:+.3f} ms from the coordinator's "
               f"(+- {error * 1e3:.3f} ms)")
        if abs(svc.clock_offset) - error > OFFSET_WARN:  # beyond 1 ms for certain, not a slow round trip's doubt
            log.warning("%s; paced trials assume clocks in sync (chrony or PTP)", say)
        else:
            log.info("%s", say)
    with bus.lock:
        shake = Handshake(svc, bus)
    status_key = keys.agent_status(experiment, agent)
    next_status = 0.0
    for j in svc.tables.neighbours:
        bus.watch_tokens(keys.agent_alive(experiment, j),
                         lambda key, alive: None if alive else svc.peer_lost(keys.agent_id(key)))
    bus.watch_tokens(keys.coordinator_alive(experiment), lambda key, alive: None if alive else svc.coordinator_lost())
    while not stop.is_set() and not shake.complete:
        if time.monotonic() > deadline:
            missing = sorted(svc.neighbour_ids - (shake.heard & shake.heard_me))
            raise DilicError(f"agent {agent}: neighbours {missing} did not answer within {join_timeout:g} s")
        with bus.lock:
            shake.tick(time.monotonic())
        bus.idle(HELLO_PERIOD / 2)
    bus.declare_token(keys.agent_alive(experiment, agent))
    log.info("agent %d: ready", agent)
    spin_ns = round(spin * 1e9)
    while not stop.is_set() and not svc.ended:
        with bus.lock:
            now = time.monotonic()
            shake.tick(now)
            svc.check_watchdog(now, watchdog)
            svc.resend_report(now)
            if now >= next_status:  # for `dilic status`, through the coordinator
                next_status = now + STATUS_PERIOD
                bus.publish(status_key, svc.status())
            wake = svc.next_wake()
        if wake is None:
            bus.idle(IDLE)
        else:  # a paced trial: look again at the next sample's time, or a period on while it waits
            realtime.sleep_until(min(wake, time.monotonic_ns() + round(IDLE * 1e9)), spin_ns)
            bus.drain()  # queue delivery: what came in
            with bus.lock:
                svc.pace()
    if svc.ended:  # what it sent last (its report) still reaches a slow subscriber
        leave = time.monotonic() + LINGER
        while not stop.is_set() and time.monotonic() < leave:
            bus.idle(min(IDLE, max(0.0, leave - time.monotonic())))
    return svc


def _locked(bus: Bus, fn: Callable, *args):
    with bus.lock:
        return fn(*args)


class CoordinatorNode:
    """The coordinator's process loop; :meth:`run` drives every trial."""

    def __init__(self, *, experiment: Experiment, bus: Bus, out: Path | None = None,
                 resume: ResultsWriter | None = None, rate: float | None = None, hold: int = DEFAULT_HOLD,
                 trial_dtype: str = "float32") -> None:
        """A new run writing to ``out`` (None: no results folder), or, with ``resume``,
        the run of that folder, continued after its last recorded trial. ``rate``:
        pace the trials at this many samples per second (None: as fast as the team
        can); ``hold``: the periods an agent waits for a neighbour's late state;
        ``trial_dtype``: the trials' float series (ResultsWriter)."""
        self.exp, self.bus = experiment, bus
        self.rate, self.hold = rate, hold
        if resume is not None:
            self.writer, self.run_id = resume, resume.run
        else:
            # A fresh identity per run: agents resume a checkpoint only of this run.
            self.run_id = f"{experiment.name}-{uuid.uuid4().hex[:12]}"
            self.writer = ResultsWriter(out, experiment, self.run_id, trial_dtype=trial_dtype) if out is not None else None
        self.first = self.writer.recorded + 1 if self.writer is not None else 1
        # a resumed run goes on with the P its failed trials backed off
        failures = early_ends(self.writer.rows).failures if self.writer is not None else 0
        self.co = Coordinator(experiment=experiment, bus=bus, run=self.run_id, failures=failures)
        if resume is None and self.writer is not None:
            self.writer.write_models(self.co.models())
        self.alive: set[int] = set()  # agents whose token is up
        self.sessions: dict[str, set[str]] = {}  # identity: its sessions at the router (a locked-down team)
        self._session_notes = SessionNotes()
        self._stops: queue.SimpleQueue[tuple[str, int | None]] = queue.SimpleQueue()  # (reason, at_sample)
        self.statuses: dict[int, Status] = {}
        self.history: collections.deque[TrialLine] = collections.deque(maxlen=HISTORY)  # for dilic watch
        self.iteration = 0
        self._ended = False  # the End was sent: agents leaving is expected
        name = experiment.name
        self.co.serve(busy=self._busy)
        bus.serve(keys.stop_request(name), self._on_stop_request)
        bus.subscribe(keys.agent_statuses(name), self._on_status)
        bus.serve(keys.team_status(name), self._team_status)
        bus.serve(keys.clock(name), lambda key, payload: ClockReading(experiment=name, time=time.time()))
        bus.watch_tokens(keys.agent_alive(name, "*"), self._on_token)
        bus.watch_tokens(keys.router_sessions(), self._on_session)
        bus.declare_token(keys.coordinator_alive(name))

    def _on_stop_request(self, key: str, payload: Message | None) -> Message | None:
        # runs on a transport thread: hand over to the main loop
        if payload is not None and not (isinstance(payload, StopRequest) and payload.experiment == self.exp.name):
            self.co.refuse("a stop request that is not a StopRequest of this experiment")
            return None
        at = payload.at_sample if payload is not None else None
        self._stops.put(("stop requested" if at is None else f"stop requested at sample {at}", at))
        return StopRequest(experiment=self.exp.name, reason="accepted", at_sample=at)

    def _on_status(self, key: str, msg: Message) -> None:
        if not (isinstance(msg, Status) and msg.experiment == self.exp.name and msg.agent == keys.agent_id(key)
                and msg.agent in self.co.ids):
            self.co.refuse("a status whose agent or experiment does not match its key")
        elif not (msg.iteration <= self.exp.iterations and msg.sample <= self.exp.samples
                  and math.isfinite(msg.gamma_hat_rms) and msg.gamma_hat_rms >= 0):
            self.co.refuse("a status beyond the experiment's trials and samples, or with a non-finite rms")
        else:
            self.statuses[msg.agent] = msg

    def _team_status(self, key: str, payload: Message | None) -> Message:
        # runs on a transport thread: reads a snapshot only
        return TeamStatus(experiment=self.exp.name, iteration=self.iteration, iterations=self.exp.iterations,
                          alive=sorted(self.alive), agents=[self.statuses[i] for i in sorted(dict(self.statuses))],
                          ids=list(self.co.ids), history=list(self.history))

    def _on_token(self, key: str, alive: bool) -> None:
        i = keys.agent_id(key)
        if i is None:
            return
        if alive:
            if i not in self.alive:
                log.info("agent %d: joined", i)
            self.alive.add(i)
        else:
            self.alive.discard(i)
            if self._ended:  # it left because the experiment is over
                log.info("agent %d: left", i)
                return
            if i in self.doubled():  # one of its two sessions left (its trials are held anyway)
                log.info("agent %d: its presence token went with one of its sessions", i)
                return
            log.warning("agent %d: gone (its process ended or its link was lost)", i)
            self.co.agent_lost(i, "process ended or unreachable")

    def _busy(self, i: int) -> bool:
        """Agent i's configuration is refused to a second process while its token is
        up; but not where the router vouches for the sessions of its credential (a
        locked-down team): there the asker is one of them, and a second session
        holds the team (:meth:`doubled`) until one is left. Refusing it there raced
        with the router's report: a real agent that asked while a twin held its
        token was sent away, and the team waited for the twin."""
        return i in self.alive and not self.sessions.get(access.agent_name(i))

    def doubled(self) -> dict[int, list[str]]:
        """Agents whose credential more than one session holds at the router (the
        sessions' Zenoh ids): they count as absent, since no one can tell which
        session is the agent. Known only in a locked-down team (``dilic router``)."""
        return {i: sorted(z) for i in self.co.ids if len(z := self.sessions.get(access.agent_name(i), ())) > 1}

    def coordinator_doubled(self) -> int:
        """Sessions that hold the coordinator's credential at the router, when more than
        one does (else 0): another process has this coordinator's certificate, and could
        start, stop or end trials as it. No trial runs until one session is left."""
        n = len(self.sessions.get("coordinator", ()))
        return n if n > 1 else 0

    def ready(self) -> set[int]:
        if self.coordinator_doubled():
            return set()  # as strict as an agent's twin: no one trial can be trusted to come from us
        return self.alive - set(self.doubled())

    def _session_warning(self, who: str, text: str, *args) -> None:
        if self._session_notes.due(who):
            log.warning(text, *args)

    def _on_session(self, key: str, alive: bool) -> None:
        at = keys.session_of(key)
        if at is None:
            return
        who, zid = at
        held = self.sessions.setdefault(who, set())
        before = len(held)
        (held.add if alive else held.discard)(zid)
        if len(held) == before:
            return
        i = next((i for i in self.co.ids if access.agent_name(i) == who), None)
        zids = SessionNotes.zids(held)
        if who == "coordinator":
            if len(held) > 1:
                self._session_warning(who, "the coordinator's credential is held by %d sessions at the router (%s): "
                                      "another process has it; no trial runs until one session is left",
                                      len(held), zids)
                self.co.stop(f"the coordinator's credential is held by {len(held)} sessions at the router")
            elif before > 1:
                log.info("the coordinator's credential: one session again")
                self._session_notes.clear(who)
            return
        if i is None:
            return
        if len(held) > 1:
            self._session_warning(who, "agent %d: its credential (%s) is held by %d sessions at the router (%s): "
                                  "another process has it, or the agent reconnected before its old link's lease "
                                  "ended; agent %d counts as absent until one session is left",
                                  i, who, len(held), zids, i)
            self.co.stop(f"agent {i}'s credential is held by {len(held)} sessions at the router")
        elif before > 1:
            log.info("agent %d: one session again", i)
            self._session_notes.clear(who)

    def wait_for_agents(self, timeout: float) -> None:
        ids = set(self.co.ids)
        if not self.bus.run_until(lambda: ids <= self.ready(), timeout):
            absent = sorted(ids - self.alive - self.co.configured)
            waiting = sorted((ids - self.alive) & self.co.configured)
            doubled = self.doubled()
            msg = f"agents {absent} did not join within {timeout:g} s" if absent else f"the team was not ready within {timeout:g} s"
            if waiting:
                msg += f" (agents {waiting} have their configuration and wait for their neighbours)"
            if absent or waiting:
                msg += (f"; start each missing agent with `dilic agent --id I --experiment {self.exp.name} "
                        "--connect <this coordinator's endpoint>`")
            for i, z in doubled.items():
                msg += (f"; agent {i}'s credential is held by {len(z)} sessions at the router ({', '.join(z)}): stop "
                        f"the process that should not have it, or revoke {access.agent_name(i)}'s certificate")
            if self.coordinator_doubled():
                msg += (f"; the coordinator's credential is held by {self.coordinator_doubled()} sessions at the "
                        "router: stop the other process that has it, or revoke the coordinator's certificate")
            raise DilicError(msg)

    def run(self, *, join_timeout: float = 60.0, rejoin_timeout: float = 120.0,
            on_trial: Callable[[TrialResult, list[dict]], None] | None = None) -> list[dict]:
        """Every trial; before each, the whole team must be alive (a restarted
        agent rejoins; after ``rejoin_timeout`` s without it the run ends)."""
        self.wait_for_agents(join_timeout)
        rows: list[dict] = []
        try:
            for k in range(self.first, self.exp.iterations + 1):
                if k > self.first and set(self.co.ids) - self.ready():
                    if self.coordinator_doubled():
                        log.warning("trial %d waits until the coordinator's credential is held by one session", k)
                    else:
                        log.warning("trial %d waits for agents %s to come back", k,
                                    sorted(set(self.co.ids) - self.ready()))
                    self.wait_for_agents(rejoin_timeout)
                pace = None if self.rate is None else Pace(t0=time.time() + START_LEAD, period=1 / self.rate,
                                                          hold=self.hold)
                with self.bus.lock:
                    start = self.co.start(k, pace)
                self.iteration = k
                log.info("trial %d: started, %d samples", k, start.samples)
                stopped = None  # when the trial was stopped
                while not self.co.complete():
                    self.bus.poll(0.05)
                    while not self._stops.empty():
                        reason, at = self._stops.get()
                        log.info("trial %d: %s", k, reason)
                        with self.bus.lock:
                            self.co.stop(reason, at_sample=at)
                        if stopped is None and self.co.stopping:
                            stopped = time.monotonic()
                    if stopped is None and self.co.stopping:
                        stopped = time.monotonic()
                if stopped is not None:
                    log.info("trial %d: every agent ended within %.3f s of the stop", k, time.monotonic() - stopped)
                with self.bus.lock:
                    result = self.co.result()
                trial_rows = self.writer.add(result) if self.writer is not None else result.rows(self.exp.dt)
                rows.extend(trial_rows)
                by_agent = {r["agent"]: r["gamma_rms"] for r in trial_rows}
                self.history.append(TrialLine(iteration=k, samples=result.executed, status=result.status.text,
                                              gamma_rms=[by_agent.get(i, math.nan) for i in self.co.ids]))
                if on_trial is not None:
                    on_trial(result, trial_rows)
        finally:
            self._ended = True
            refused = {**self.bus.refused, **self.co.refused}
            if refused:  # each reason was logged the first time; the totals once, at the end
                log.warning("refused %d messages: %s", sum(refused.values()),
                            "; ".join(f"{n} x {r}" for r, n in sorted(refused.items(), key=lambda x: -x[1])))
            self.bus.publish(keys.end(self.exp.name), End(experiment=self.exp.name, reason="experiment over"))
            # agents leave when they hear it; their tokens going away confirms that
            self.bus.run_until(lambda: not self.alive, 3.0)
        return rows
