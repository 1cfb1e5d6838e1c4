"""The coordinator: serves each agent its slice, draws T_k, starts and stops trials,
collects the agents' reports and computes the metrics (it alone knows q_0 and
every eps_i0)."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import (
    AgentConfig, AgentReport, End, LeaderSlice, Message, NeighbourSlice, TrialStart, TrialStop,
)

from .bus import Bus
from .service import COMPLETE
from .config import Experiment
from .metrics import impedance_error, reference_table, trial_metrics
from .trial_length import draw_length, samples_of

log = logging.getLogger(__name__)


def config_run_id(exp: Experiment) -> str:
    """A run identity that depends only on the experiment (the in-process simulation:
    the same configuration gives the same bytes everywhere, checkpoints included)."""
    return "sim-" + hashlib.sha256(exp.to_toml().encode()).hexdigest()[:16]


def agent_slice(exp: Experiment, i: int, run: str = "") -> AgentConfig:
    """What agent i may know: its plant, its neighbours with eps_ij, and (a leader
    only) the reference and eps_i0."""
    spec = exp.agent(i)
    graph = exp.graph
    eps = {a.id: a.offset for a in exp.agents}
    q0 = exp.reference.value(0.0, 0)
    q0d = exp.reference.value(0.0, 1)
    leader = None
    if i in graph.leaders:
        leader = LeaderSlice(weight=1.0, eps=spec.offset, reference=exp.reference)
    return AgentConfig(
        experiment=exp.name, run=run, agent=i, dt=exp.dt, samples=exp.samples, arm=spec.arm,
        # The plant starts aligned (A3): the robot is placed at q_0(0) + eps_i0. This is
        # the plant's initial condition; the controller never reads it.
        initial_q=[a + b for a, b in zip(q0, spec.offset)], initial_qd=q0d,
        interaction_force=spec.interaction_force or exp.interaction_force,
        disturbance=spec.disturbance or exp.disturbance,
        neighbours=[
            NeighbourSlice(id=j, weight=w, eps=[a - b for a, b in zip(eps[i], eps[j])])
            for j, w in graph.neighbours(i)
        ],
        leader=leader,
        eta_alpha=exp.gains.eta_alpha, eta_theta=exp.gains.eta_theta,
        eta_sigma=exp.gains.eta_sigma, eta_r=exp.gains.eta_r,
        bounds=exp.bounds, q_filter=exp.q_filter,
    )


@dataclass
class AgentResult:
    """One agent's trial as the coordinator records it."""

    report: AgentReport
    gamma: np.ndarray  # (S_k, n) impedance error at t_s
    metrics: dict[str, float]  # section 8


@dataclass
class TrialResult:
    iteration: int
    samples: int  # S_k drawn
    trial_length: float  # T_k drawn [s]
    agents: dict[int, AgentResult]

    def rows(self, dt: float) -> list[dict]:
        """The metrics.csv rows of this trial, one per agent (columns: metrics.COLUMNS)."""
        return [
            {"iteration": self.iteration, "agent": i, "samples": a.report.samples,
             "trial_length": a.report.samples * dt, **a.metrics, "status": a.report.status}
            for i, a in sorted(self.agents.items())
        ]


class Coordinator:
    """Drives the experiment over a bus; call :meth:`serve`, then :meth:`start` per trial."""

    def __init__(self, *, experiment: Experiment, bus: Bus, run: str = "") -> None:
        self.exp, self.bus, self.run = experiment, bus, run
        self.ids = [a.id for a in experiment.agents]
        self._q0, self._q0d = reference_table(experiment.reference, experiment.samples, experiment.dt)
        self._reports: dict[int, AgentReport] = {}
        self._lost: dict[int, str] = {}  # agents gone during the running trial, and why
        self._stopped = False
        self._running: TrialStart | None = None
        self._length = 0.0
        self.configured: set[int] = set()  # agents that asked for their slice
        bus.subscribe(keys.agent_reports(experiment.name), self._on_report)

    def serve(self, busy: Callable[[int], bool] = lambda i: False) -> None:
        """Answer every agent's request for its configuration slice; an id for which
        ``busy(id)`` holds (a process with that id is alive) is told to go away."""
        slices = {i: agent_slice(self.exp, i, run=self.run) for i in self.ids}

        def respond(key: str) -> Message | None:
            i = keys.agent_id(key)
            if i in slices and busy(i):
                return End(experiment=self.exp.name, reason=(
                    f"agent {i} of experiment '{self.exp.name}' is already running (its presence token is alive); "
                    "stop that process first, or give this one another --id"))
            if i in slices:
                self.configured.add(i)
            return slices.get(i)

        self.bus.serve(keys.agent_config(self.exp.name, "*"), respond)

    def draw(self, k: int) -> tuple[float, int]:
        """(T_k, S_k) of iteration k."""
        e = self.exp
        T_k = draw_length(e.trial_length, T=e.T, seed=e.seed, iteration=k)
        S_k = samples_of(T_k, e.dt, e.samples)
        return S_k * e.dt, S_k

    def start(self, k: int) -> TrialStart:
        e = self.exp
        self._length, S_k = self.draw(k)
        M_d, C_d, K_d = e.impedance.at(k)
        msg = TrialStart(experiment=e.name, iteration=k, samples=S_k, M_d=M_d, C_d=C_d, K_d=K_d,
                         P=e.gains.P_at(k, e.n))
        self._reports = {}
        self._lost = {}
        self._stopped = False
        self._running = msg
        self.bus.publish(keys.trial_start(e.name), msg)
        return msg

    @property
    def stopping(self) -> bool:
        """The running trial was ended early (a stop was sent)."""
        return self._stopped

    def stop(self, reason: str) -> None:
        if self._running is not None:
            self._stopped = True
            self.bus.publish(keys.trial_stop(self.exp.name),
                             TrialStop(experiment=self.exp.name, iteration=self._running.iteration, reason=reason))

    def _on_report(self, key: str, msg: Message) -> None:
        if (isinstance(msg, AgentReport) and self._running is not None and msg.experiment == self.exp.name
                and msg.iteration == self._running.iteration and msg.agent == keys.agent_id(key)
                and msg.agent in self.ids and msg.q.shape[1:] == (self.exp.n,)):
            self._reports[msg.agent] = msg
            if msg.status != COMPLETE and self.missing():
                # one agent could not go on: the trial ends early for the whole team
                self.stop(f"agent {msg.agent} {msg.status}")

    def agent_lost(self, i: int, why: str) -> None:
        """Agent i's process is gone: the running trial ends for everyone, and its
        report is not awaited (its row says how far its neighbours saw it get)."""
        if self._running is not None and i in self.ids and i not in self._reports:
            self._lost[i] = why
            self.stop(f"agent {i} {why}")

    def missing(self) -> list[int]:
        """Agents whose report of the running trial is still awaited."""
        return [i for i in self.ids if i not in self._reports and i not in self._lost]

    def complete(self) -> bool:
        return self._running is not None and not self.missing()

    def result(self) -> TrialResult:
        """Metrics of the running trial from every report (call when :meth:`complete`)."""
        start = self._running
        gains = self.exp.gains_at(start.iteration)
        agents = {}
        for i, why in self._lost.items():
            if i not in self._reports:  # its report may still have come in
                self._reports[i] = self._lost_report(i, why)
        for i in self.ids:
            rep = self._reports[i]
            if rep.base != start.iteration - 1:
                log.warning("trial %d: agent %d learned from the profiles of trial %d, not %d "
                            "(it had no checkpoint of this run after trial %d)",
                            start.iteration, i, rep.base, start.iteration - 1, rep.base)
            gamma = impedance_error(rep.q, rep.qd, rep.tau_l, self._q0, self._q0d,
                                    self.exp.agent(i).offset, gains.lam)
            agents[i] = AgentResult(report=rep, gamma=gamma, metrics=trial_metrics(gamma, rep.tau, self.exp.dt))
        self._running = None
        self._lost = {}
        return TrialResult(iteration=start.iteration, samples=start.samples,
                           trial_length=self._length, agents=agents)

    def _lost_report(self, i: int, why: str) -> AgentReport:
        # How far it got: the last of its states that a neighbour received (it had
        # stepped that many samples). Its trajectory and this trial's learning died
        # with it; it resumes from its checkpoint of the trial before.
        seen = [s for rep in self._reports.values() for j, s in rep.heard if j == i]
        n, empty = self.exp.n, np.zeros((0, self.exp.n))
        return AgentReport(
            experiment=self.exp.name, iteration=self._running.iteration, agent=i,
            samples=max(seen, default=0), status=why, heard=[], base=self._running.iteration - 1,
            q=empty, qd=empty, tau_l=empty, tau=empty, delta=empty,
            alpha=np.zeros(0), theta=np.zeros((0, 3)), sigma=np.zeros((0, n)), r=np.zeros((0, n)),
        )
