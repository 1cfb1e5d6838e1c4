"""The agent service: one manipulator (plant, controller, learner) behind the bus.

Event-driven: every message that arrives is handled at once, and handling a
message may publish others. Per sample it publishes its state and steps as soon
as it holds its neighbours' states of that same sample; no global barrier.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from array import array
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import AgentConfig, AgentReport, AgentState, End, Message, Status, TrialStart, TrialStop

from . import plant as plant_mod
from .impedance import ImpedanceGains, split
from .law import LawParams, LeaderTerm, Link, Profiles, TrialLearner, filter_step, load_q_filter
from .bus import Bus
from .errors import DilicError
from .storage import Checkpoint, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)

COMPLETE = "complete"
TRAJECTORY = ("q", "qd", "tau_l", "tau", "delta")


@dataclass
class _Trial:
    iteration: int
    samples: int  # S_k requested
    gains: ImpedanceGains
    learner: TrialLearner
    q: list[float]
    qd: list[float]
    tl: list[float]
    base: int  # the trial whose profiles this one starts from
    s: int = 0  # the sample whose step comes next
    heard: dict[int, int] = field(default_factory=dict)  # last sample received from each neighbour
    # trajectory so far, flat float buffers (no per-sample objects for the GC to scan)
    traj: dict[str, array] = field(default_factory=lambda: {k: array("d") for k in TRAJECTORY})


class AgentService:
    """Runs agent ``agent`` of ``experiment``; configured by the coordinator's slice.

    ``checkpoint``: where the agent keeps its learned profiles after each trial
    (and from where it resumes them when it starts again).
    """

    def __init__(self, *, agent: int, experiment: str, bus: Bus, checkpoint: Path | None = None) -> None:
        self.id, self.experiment, self.bus = agent, experiment, bus
        self.checkpoint = checkpoint
        self.config: AgentConfig | None = None
        self.profiles: Profiles | None = None
        self.trial: _Trial | None = None
        self.last_iteration = 0  # the last trial this agent finished
        self._before: Profiles | None = None  # the profiles that trial started from
        # The coordinator may not have recorded the last trial: it was lost since,
        # or this process started from a checkpoint. A start of that trial then
        # means "run it again" (a resumed coordinator), from self._before.
        self._unconfirmed = False
        self.ended = False  # the coordinator declared the experiment over
        self._progress = 0.0  # monotonic time of the last trial start or step (watchdog)
        self.dropped: dict[str, int] = defaultdict(int)  # refused messages, by reason
        # states of neighbours, by (iteration, sample), arriving before we need them
        self._inbox: dict[tuple[int, int], dict[int, AgentState]] = defaultdict(dict)
        self._state_key = keys.agent_state(experiment, agent)

    # configuration

    def fetch_config(self, timeout: float) -> bool:
        """Ask the coordinator for this agent's slice; True once configured."""
        msg = self.bus.request(keys.agent_config(self.experiment, self.id), timeout)
        if msg is None:
            return False
        if isinstance(msg, End):  # the coordinator refuses this agent, and says why
            raise DilicError(msg.reason)
        self.configure(msg)
        return True

    def configure(self, msg: Message) -> None:
        """Take this agent's configuration slice (the same one again is a no-op)."""
        if not isinstance(msg, AgentConfig) or msg.agent != self.id or msg.experiment != self.experiment:
            raise DilicError(f"agent {self.id}: the coordinator sent a configuration for another agent")
        if self.config is not None:
            if msg != self.config:
                raise DilicError(f"agent {self.id}: a second, different configuration; restart the agent")
            return
        self.config = c = msg
        S, dt = c.samples, c.dt
        self.sim_arm = c.arm.plant()
        # Known signals on the half-sample grid t_h = h dt / 2, h = 0..2S (RK4 stages).
        times = [(h // 2) * dt + (0.5 * dt if h % 2 else 0.0) for h in range(2 * S + 1)]
        self.tau_e = c.interaction_force.table(times)  # measured, the controller reads it
        dist = c.disturbance.table(times)  # the plant's only
        net = [(d[0] - te[0], d[1] - te[1]) for te, d in zip(self.tau_e, dist)]
        self.sim = plant_mod.Simulator(self.sim_arm, dt, net)
        self.regressor = functools.partial(plant_mod.regressor, c.arm.g)
        self._limits = (c.arm.q_min[0], c.arm.q_max[0], c.arm.q_min[1], c.arm.q_max[1], c.arm.qd_max[0], c.arm.qd_max[1])
        self.links = [Link(id=nb.id, weight=nb.weight, eps=tuple(nb.eps)) for nb in c.neighbours]
        self.leader_data = None
        if c.leader is not None:
            ts = [s * dt for s in range(S)]
            ref = c.leader.reference
            self.leader_data = (c.leader.weight, tuple(c.leader.eps), ref.table(ts, 0), ref.table(ts, 1), ref.table(ts, 2))
        if c.q_filter.f_q > 0:
            load_q_filter()
        n, p = plant_mod.N_JOINTS, plant_mod.N_PARAMS
        self.profiles = Profiles.initial(S, n, p)
        if self.checkpoint is not None:
            saved = load_checkpoint(self.checkpoint)
            if saved is not None:
                if saved.run == c.run and saved.profiles.alpha.shape == (S,):
                    self.last_iteration, self.profiles, self._before = saved.iteration, saved.profiles, saved.before
                    self._unconfirmed = True
                    log.info("agent %d: resumed its profiles after trial %d from %s", self.id, saved.iteration, self.checkpoint)
                else:
                    log.info("agent %d: %s is of another run; starting with fresh profiles", self.id, self.checkpoint)
        self._n = len(c.initial_q)
        self.neighbour_ids = {link.id for link in self.links}
        self._state_keys = {keys.agent_state(self.experiment, link.id): link.id for link in self.links}
        for key in self._state_keys:
            self.bus.subscribe(key, self._on_state)
        self.bus.subscribe(keys.trial_start(self.experiment), self._on_start)
        self.bus.subscribe(keys.trial_stop(self.experiment), self._on_stop)
        self.bus.subscribe(keys.end(self.experiment), self._on_end)

    # trials

    def _on_start(self, key: str, msg: Message) -> None:
        c = self.config
        if not isinstance(msg, TrialStart) or c is None or msg.experiment != self.experiment:
            self._drop("not a trial start of this experiment")
            return
        if self.trial is not None:
            if msg.iteration == self.trial.iteration:
                return  # a repeat of the running trial's start
            self._finish(f"superseded by trial {msg.iteration}")
        if msg.iteration == self.last_iteration and self._unconfirmed and self._before is not None:
            # a resumed coordinator that never recorded this trial runs it again
            log.warning("agent %d: trial %d runs again (the coordinator did not record it); "
                        "learning restarts from the profiles before it", self.id, msg.iteration)
            self.profiles, self.last_iteration = self._before, msg.iteration - 1
        if msg.iteration <= self.last_iteration:
            self._drop("start of a finished trial")
            return
        if msg.iteration > self.last_iteration + 1:
            log.warning("agent %d: trial %d starts from the profiles of trial %d (no checkpoint of this run after it)",
                        self.id, msg.iteration, self.last_iteration)
        self._unconfirmed = False
        self._before = self.profiles
        gains = split(msg.M_d, msg.C_d, msg.K_d)
        params = LawParams(
            P=tuple(msg.P), eta_alpha=c.eta_alpha, eta_theta=c.eta_theta, eta_sigma=c.eta_sigma,
            eta_r=c.eta_r, alpha_min=c.bounds.alpha_min, alpha_max=c.bounds.alpha_max,
            theta_bound=c.bounds.theta, sigma_bound=c.bounds.sigma, r_bound=c.bounds.r,
        )
        leader = None
        if self.leader_data is not None:
            w, eps, q0, q0d, q0dd = self.leader_data
            leader = LeaderTerm(weight=w, eps=eps, q0=q0, q0d=q0d, q0dd=q0dd)
        learner = TrialLearner(params=params, gains=gains, P=msg.P, prev=self.profiles,
                               regressor=self.regressor, leader=leader)
        # Every trial starts from the aligned initial state (A3), tau_l(0) = 0.
        self.trial = _Trial(
            iteration=msg.iteration, samples=min(msg.samples, c.samples), base=self.last_iteration,
            gains=gains, learner=learner,
            q=list(c.initial_q), qd=list(c.initial_qd), tl=[0.0] * len(c.initial_q),
        )
        for stale in [k for k in self._inbox if k[0] < msg.iteration]:
            del self._inbox[stale]
        self._progress = time.monotonic()
        self._publish_state()
        self._advance()

    def _on_stop(self, key: str, msg: Message) -> None:
        if not isinstance(msg, TrialStop) or msg.experiment != self.experiment:
            self._drop("not a trial stop of this experiment")
            return
        if self.trial is not None and msg.iteration == self.trial.iteration:
            self._finish(f"stopped: {msg.reason}")

    def _on_state(self, key: str, msg: Message) -> None:
        if not isinstance(msg, AgentState):
            self._drop("not a state on a state key")
            return
        if msg.agent != self._state_keys.get(key) or msg.experiment != self.experiment:
            self._drop("state whose agent or experiment does not match its key")
            return
        if len(msg.q) != self._n or len(msg.qd) != self._n or len(msg.tau_l) != self._n:
            self._drop(f"state with vectors of the wrong length (the arms have {self._n} joints)")
            return
        t = self.trial
        running = t.iteration if t is not None else self.last_iteration + 1
        if msg.iteration < running:
            # a neighbour's last states of a trial that ended early here: expected, not an error
            self._drop("state of a finished trial", quiet=msg.iteration == self.last_iteration)
            return
        # Lock-step bounds what a neighbour can send: it needs our state s to step s,
        # so it is at most one sample ahead of us, and in a trial we have not started
        # yet it can only be at sample 0. Anything else is not from a neighbour.
        if t is not None and msg.iteration == t.iteration:
            ok = t.s <= msg.sample <= t.s + 1
        else:
            ok = msg.iteration == running + (t is not None) and msg.sample == 0
        if not ok:
            self._drop("state out of lock-step (a past or future sample or trial)")
            return
        slot = self._inbox[(msg.iteration, msg.sample)]
        if msg.agent in slot:
            self._drop("a second state for the same sample")
            return
        slot[msg.agent] = msg
        if t is not None and msg.iteration == t.iteration:
            t.heard[msg.agent] = msg.sample
        self._advance()

    def _on_end(self, key: str, msg: Message) -> None:
        if not isinstance(msg, End) or msg.experiment != self.experiment:
            self._drop("not an end of this experiment")
            return
        if self.trial is not None:
            self._finish("stopped: experiment ended")
        self.ended = True

    # supervision, called by a networked agent's loop (never in the in-process simulation)

    def check_watchdog(self, now: float, timeout: float) -> None:
        """End the running trial if no sample could be stepped for ``timeout`` s."""
        t = self.trial
        if t is not None and now - self._progress > timeout:
            got = self._inbox.get((t.iteration, t.s), {})
            missing = [link.id for link in self.links if link.id not in got]
            self._finish(f"timeout: no state from agent {', '.join(map(str, missing))} for {timeout:g} s")

    def peer_lost(self, agent: int) -> None:
        """A neighbour's process is gone: the running trial ends here."""
        if self.trial is not None and agent in self.neighbour_ids:
            self._finish(f"peer lost: agent {agent}")

    def coordinator_lost(self) -> None:
        """The coordinator's process is gone: end the running trial here, keep the
        profiles (checkpointed) and wait for a coordinator to come back."""
        if self.trial is not None:
            log.warning("agent %d: the coordinator is gone; trial %d ends here", self.id, self.trial.iteration)
            self._finish("stopped: coordinator lost")
        self._unconfirmed = True

    def status(self) -> Status:
        t = self.trial
        return Status(experiment=self.experiment, agent=self.id,
                      iteration=t.iteration if t is not None else self.last_iteration,
                      sample=t.s if t is not None else 0, running=t is not None,
                      refused=sum(self.dropped.values()) + sum(self.bus.refused.values()))

    def _publish_state(self) -> None:
        t = self.trial
        self.bus.publish(self._state_key, AgentState(
            experiment=self.experiment, iteration=t.iteration, sample=t.s, agent=self.id,
            q=t.q, qd=t.qd, tau_l=t.tl
        ))

    def _advance(self) -> None:
        """Step every sample whose neighbour states are all here."""
        t = self.trial
        if t is None:
            return
        links, inbox, dt, tau_e = self.links, self._inbox, self.sim.dt, self.tau_e
        lo0, hi0, lo1, hi1, v0, v1 = self._limits
        monotonic = time.monotonic
        while t.s < t.samples:
            got = inbox.get((t.iteration, t.s))
            if len(links) and (got is None or len(got) < len(links)):
                return
            s = t.s
            states = [(m.q, m.qd, m.tau_l) for m in (got[link.id] for link in links)] if links else []
            own = (t.q, t.qd, t.tl)
            tau, delta = t.learner.control(s, own, links, states, tau_e[2 * s])
            tr = t.traj
            tr["q"].extend(t.q)
            tr["qd"].extend(t.qd)
            tr["tau_l"].extend(t.tl)
            tr["tau"].extend(tau)
            tr["delta"].extend(delta)
            try:
                q, qd = self.sim.step(s, t.q, t.qd, tau)
            except (ValueError, OverflowError, ZeroDivisionError):  # an RK4 stage left the reals
                q = qd = [math.nan, math.nan]
            t.tl = filter_step(t.tl, tau_e[2 * s], tau_e[2 * s + 1], tau_e[2 * s + 2], t.gains, dt)
            inbox.pop((t.iteration, s), None)
            t.s = s + 1
            self._progress = monotonic()
            x = q[0] + q[1] + qd[0] + qd[1] + tau[0] + tau[1]
            finite = x - x == 0.0  # inf - inf and nan - nan are nan: a non-finite state or torque
            if not (finite and lo0 <= q[0] <= hi0 and lo1 <= q[1] <= hi1 and -v0 <= qd[0] <= v0 and -v1 <= qd[1] <= v1):
                # The plant has diverged, or left its joint limits (a safety stop):
                # the trial ends before this sample, for everyone (the coordinator
                # stops the others); learning takes it as a shorter T_k.
                t.learner.discard(s)
                for buf in tr.values():
                    del buf[-len(q):]
                self._finish(f"diverged at sample {s}" if not finite else
                             f"beyond joint limits at sample {s}: {self._breach(q, qd)}")
                return
            t.q, t.qd = q, qd
            if t.s < t.samples:
                self._publish_state()
        self._finish(COMPLETE)

    def _breach(self, q: list[float], qd: list[float]) -> str:
        arm = self.config.arm
        for j in range(len(q)):
            if not arm.q_min[j] <= q[j] <= arm.q_max[j]:
                return f"q{j + 1} = {q[j]:.4g} rad outside [{arm.q_min[j]:.4g}, {arm.q_max[j]:.4g}]"
        j = max(range(len(qd)), key=lambda j: abs(qd[j]) / arm.qd_max[j])
        return f"|q{j + 1}'| = {abs(qd[j]):.4g} rad/s above {arm.qd_max[j]:.4g}"

    def _finish(self, status: str) -> None:
        t, c = self.trial, self.config
        self.trial = None
        self.profiles = t.learner.finish(q_filter_hz=c.q_filter.f_q, dt=c.dt)
        self.last_iteration = t.iteration
        if self.checkpoint is not None:
            save_checkpoint(self.checkpoint, Checkpoint(iteration=t.iteration, run=c.run, profiles=self.profiles,
                                                        before=self._before))

        def arr(name: str) -> np.ndarray:
            return np.frombuffer(t.traj[name], dtype=np.float64).reshape(-1, self._n).copy()

        self.bus.publish(keys.agent_report(self.experiment, self.id), AgentReport(
            experiment=self.experiment, iteration=t.iteration, agent=self.id,
            samples=t.learner.executed, status=status, heard=sorted([j, s] for j, s in t.heard.items()), base=t.base,
            q=arr("q"), qd=arr("qd"), tau_l=arr("tau_l"), tau=arr("tau"), delta=arr("delta"),
            **self.profiles.arrays(),
        ))

    def _drop(self, reason: str, quiet: bool = False) -> None:
        if not quiet and not self.dropped[reason]:
            log.warning("agent %d: refused a message (%s); counting further ones silently", self.id, reason)
        self.dropped[reason] += 1

