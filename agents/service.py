"""The agent service: one manipulator (plant, controller, learner) behind the bus.

Event-driven: every message that arrives is handled at once, and handling a
message may publish others. Per sample it publishes its state and steps as soon
as it holds its neighbours' states of that same sample; no global barrier.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import (
    AgentConfig, AgentReport, AgentState, End, Halted, Message, Status, TrialEnd, TrialStart, TrialStop,
)

from .core import arms, ends, kernels, tables
from .bus import Bus
from .errors import DilicError
from .core.impedance import split
from .core.law import Profiles, end_trial, extend, hold_start, load_q_filter, q_filter
from .storage import Checkpoint, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


def resumable(saved: Checkpoint, c: AgentConfig) -> bool:
    """A checkpoint this agent may go on from: of this run, with profiles of its trial length."""
    return saved.run == c.run and saved.profiles.alpha.shape == (c.samples,)


def learned_profiles(c: AgentConfig, prof: Profiles, prev: Profiles, *, samples: int, written: int,
                     status: str) -> Profiles:
    """The profiles an agent keeps after a trial that ended with ``status`` after the
    team's ``samples`` (it wrote ``prof`` for ``written`` samples, starting from
    ``prev``): the learning up to ``samples``, Q-filtered; or ``prev`` itself after a
    failed trial when the configuration reverts."""
    if c.revert and ends.kind_of(status) in ends.FAILURES:
        return prev  # what this trial learned drove the arm out: keep the profiles before it
    end_trial(prof, prev, samples=samples, written=written)
    q_filter(prof, samples, c.q_filter.f_q, c.dt)
    if c.hold_start:
        hold_start(prof, samples)
    if c.extend and samples > prev.reach:
        extend(prof, samples)
    prof.reach = max(prev.reach, samples)
    return prof


def trial_report(c: AgentConfig, *, iteration: int, samples: int, status: str, base: int, traj: np.ndarray,
                 profiles: Profiles) -> AgentReport:
    """The report of one trial: the trajectory ``traj`` (S_k, 5, n) up to ``samples``, and the profiles kept."""
    tr = traj[:samples]
    return AgentReport(
        experiment=c.experiment, iteration=iteration, agent=c.agent, samples=samples, status=status, base=base,
        q=tr[:, 0].copy(), qd=tr[:, 1].copy(), tau_l=tr[:, 2].copy(), tau=tr[:, 3].copy(), delta=tr[:, 4].copy(),
        **profiles.arrays(),
    )


@dataclass
class _Trial:
    iteration: int
    samples: int  # S_k requested
    gains: np.ndarray  # (4, n) Lambda, Gamma, K_F, P
    rates: np.ndarray  # (10,) this trial's rates and bounds
    ref: np.ndarray  # (S, 3, n) a leader's reference table of this iteration
    prev: Profiles  # the profiles it starts from
    prof: Profiles  # this iteration's, written sample by sample
    X: np.ndarray  # (1 + m, 3, n) own state, then the neighbours', at sample s
    traj: np.ndarray  # (S_k, 5, n) q, q', tau_l, tau, delta per sample
    base: int  # the trial whose profiles this one starts from
    stop_at: int  # halt once this many samples are done (S_k, or lower when stopped)
    # The stop named its sample (a breach elsewhere, or ``dilic stop --at-sample``):
    # step that sample too, kept by no one, to see whether this arm breaches there
    # as well, as every arm is seen to in the lock-step team engine, so that the
    # status names the same agent in every transport.
    probe: bool = False
    s: int = 0  # the sample whose step comes next (= samples completed)
    written: int = 0  # samples whose profiles the law wrote (one more than s after a breach)
    halted: bool = False  # stopped stepping; waits for the TrialEnd
    heard: dict[int, int] = field(default_factory=dict)  # last sample received from each neighbour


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
        self.stragglers = 0  # neighbours' states that came after their trial ended here (expected)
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
        S = c.samples
        self.tables = tb = tables.build(c)
        if c.q_filter.f_q > 0:
            load_q_filter()
        n = tb.n
        self.model, self.plant = arms.build(c.arm, c.dt, tb.tab)
        # the paper's arm simulated by its own model: one compiled call per sample
        self._fused = c.arm.model == "two_link" and c.arm.plant == "model"
        self.profiles = Profiles.initial(S, n, self.model.p)
        if self.checkpoint is not None:
            saved = load_checkpoint(self.checkpoint)
            if saved is not None:
                if resumable(saved, c):
                    self.last_iteration, self.profiles, self._before = saved.iteration, saved.profiles, saved.before
                    self._unconfirmed = True
                    log.info("agent %d: resumed its profiles after trial %d from %s", self.id, saved.iteration, self.checkpoint)
                else:
                    log.info("agent %d: %s is of another run; starting with fresh profiles", self.id, self.checkpoint)
        self._nbr = np.arange(1, 1 + len(tb.neighbours), dtype=np.int64)  # rows of X
        self._row = {j: 1 + k for k, j in enumerate(tb.neighbours)}
        self._out, self._work = np.zeros((4, n)), np.zeros((3, 3))
        self._Psi, self._dn = np.zeros((n, self.model.p)), np.zeros(n)
        self._n = n
        self.neighbour_ids = set(tb.neighbours)
        self._state_keys = {keys.agent_state(self.experiment, j): j for j in tb.neighbours}
        for key in self._state_keys:
            self.bus.subscribe(key, self._on_state)
        self.bus.subscribe(keys.trial_start(self.experiment), self._on_start)
        self.bus.subscribe(keys.trial_stop(self.experiment), self._on_stop)
        self.bus.subscribe(keys.trial_end(self.experiment), self._on_trial_end)
        self.bus.subscribe(keys.end(self.experiment), self._on_end)

    @property
    def leader(self) -> bool:
        return self.tables.leader

    # trials

    def _on_start(self, key: str, msg: Message) -> None:
        c = self.config
        if not isinstance(msg, TrialStart) or c is None or msg.experiment != self.experiment:
            self._drop("not a trial start of this experiment")
            return
        if self.trial is not None:
            if msg.iteration == self.trial.iteration:
                return  # a repeat of the running trial's start
            self._finish(None, ends.status(ends.STOPPED, f"superseded by trial {msg.iteration}"))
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
        S_k = min(msg.samples, c.samples)
        tb = self.tables
        X = np.zeros((1 + len(tb.neighbours), 4, tb.n))
        X[0] = tb.x0  # every trial starts from the aligned initial state (A3), tau_l(0) = 0
        self.trial = _Trial(
            iteration=msg.iteration, samples=S_k, base=self.last_iteration,
            gains=tables.gains_array(gains, msg.P, c.input_scale), rates=tables.trial_rates(c, tb, gains, msg.P), ref=tb.ref(gains),
            prev=self.profiles, prof=self.profiles.copy(), X=X, traj=np.zeros((S_k, 5, tb.n)), stop_at=S_k,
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
        t = self.trial
        if t is not None and msg.iteration == t.iteration and not t.halted:
            if msg.at_sample is None:
                t.stop_at, t.probe = min(t.stop_at, t.s), False
            elif msg.at_sample < t.stop_at:
                t.stop_at, t.probe = msg.at_sample, True
            self._advance()

    def _on_trial_end(self, key: str, msg: Message) -> None:
        if not isinstance(msg, TrialEnd) or msg.experiment != self.experiment:
            self._drop("not a trial end of this experiment")
            return
        t = self.trial
        if t is not None and msg.iteration == t.iteration:
            self._finish(msg.samples, msg.status)

    def _on_state(self, key: str, msg: Message) -> None:
        if not isinstance(msg, AgentState):
            self._drop("not a state on a state key")
            return
        if msg.agent != self._state_keys.get(key) or msg.experiment != self.experiment:
            self._drop("state whose agent or experiment does not match its key")
            return
        if len(msg.q) != self._n or len(msg.qd) != self._n or len(msg.tau_l) != self._n or len(msg.gamma_hat) != self._n:
            self._drop(f"state with vectors of the wrong length (the arms have {self._n} joints)")
            return
        t = self.trial
        # Between trials, the next one is usually last_iteration + 1; but the last one
        # may run again (a resumed coordinator that never recorded it), and a neighbour
        # may start it before this agent hears the start.
        if t is not None:
            running = t.iteration
        else:
            running = self.last_iteration + (0 if self._unconfirmed else 1)
        if msg.iteration < running:
            if msg.iteration == self.last_iteration:
                self.stragglers += 1  # a neighbour's last states of a trial that ended early here: expected
            else:
                self._drop("state of a finished trial")
            return
        # Lock-step bounds what a neighbour can send: it needs our state s to step s,
        # so it is at most one sample ahead of us, and in a trial we have not started
        # yet it can only be at sample 0. Anything else is not from a neighbour. An
        # agent between trials may have resumed an older checkpoint: the next trial
        # can be any later one (its start may come after a neighbour's first state).
        if t is not None and msg.iteration == t.iteration:
            ok = t.s <= msg.sample <= t.s + 1
        elif t is None:
            ok = msg.iteration >= running and msg.sample == 0
            if ok and len(self._inbox) >= 4:  # keep the few latest; junk cannot pile up
                del self._inbox[min(self._inbox)]
        else:
            ok = msg.iteration == running + 1 and msg.sample == 0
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
            self._finish(None, ends.status(ends.STOPPED, "experiment ended"))
        self.ended = True

    # supervision, called by a networked agent's loop (never in the in-process simulation)

    def check_watchdog(self, now: float, timeout: float) -> None:
        """End the running trial if no sample could be stepped for ``timeout`` s."""
        t = self.trial
        if t is not None and not t.halted and now - self._progress > timeout:
            got = self._inbox.get((t.iteration, t.s), {})
            missing = [j for j in self.tables.neighbours if j not in got]
            self._halt(ends.status(ends.TIMEOUT, f"agent {self.id} had no state from agent "
                                   f"{', '.join(map(str, missing))} for {timeout:g} s at sample {t.s}"))

    def peer_lost(self, agent: int) -> None:
        """A neighbour's process is gone: the running trial stops here."""
        t = self.trial
        if t is not None and not t.halted and agent in self.neighbour_ids:
            self._halt(ends.status(ends.LOST, f"agent {agent}, seen gone by agent {self.id} at sample {t.s}"))

    def coordinator_lost(self) -> None:
        """The coordinator's process is gone: end the running trial here, keep the
        profiles (checkpointed) and wait for a coordinator to come back."""
        if self.trial is not None:
            log.warning("agent %d: the coordinator is gone; trial %d ends here", self.id, self.trial.iteration)
            self._finish(None, ends.status(ends.STOPPED, "coordinator lost"))
        self._unconfirmed = True

    def status(self) -> Status:
        t = self.trial
        return Status(experiment=self.experiment, agent=self.id,
                      iteration=t.iteration if t is not None else self.last_iteration,
                      sample=t.s if t is not None else 0, running=t is not None,
                      refused=sum(self.dropped.values()) + sum(self.bus.refused.values()))

    def _publish_state(self) -> None:
        t = self.trial
        q, qd, tl, g = t.X[0].tolist()
        self.bus.publish(self._state_key, AgentState(
            experiment=self.experiment, iteration=t.iteration, sample=t.s, agent=self.id, q=q, qd=qd, tau_l=tl,
            gamma_hat=g,
        ))

    def _advance(self) -> None:
        """Step every sample whose neighbour states are all here, up to the trial's end."""
        t = self.trial
        if t is None or t.halted:
            return
        tb, inbox, row, out = self.tables, self._inbox, self._row, self._out
        m = len(tb.neighbours)
        X, prof, step, breach = t.X, t.prof, kernels.two_link_sample, kernels.breach
        q, qd = X[0, 0], X[0, 1]  # own state at t_s: views, valid for the whole trial
        while t.s < t.stop_at or (t.probe and t.s == t.stop_at):
            got = inbox.get((t.iteration, t.s))
            if m and (got is None or len(got) < m):
                return
            s = t.s
            if m:
                for j, msg in got.items():
                    X[row[j]] = (msg.q, msg.qd, msg.tau_l, msg.gamma_hat)
            if self._fused:
                step(s, X, 0, self._nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab, t.gains, t.rates, tb.arm,
                     tb.dt, prof.alpha, prof.theta, prof.sigma, prof.r, t.traj, out, self._work)
            else:
                try:
                    self.model.regressor(q, qd, self._Psi)
                    kernels.law_filter_sample(s, X, 0, self._nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab,
                                              t.gains, t.rates, tb.dt, self._Psi, prof.alpha, prof.theta, prof.sigma,
                                              prof.r, t.traj, out, self._dn)
                    self.plant.step(s, q, qd, t.traj[s, 3], out[0], out[1])
                except Exception as err:
                    # a model or plant (an adapter: a robot's driver) that fails ends the
                    # trial here for the team, saying why, as a breach would; learning
                    # takes the s samples before it
                    log.exception("agent %d: sample %d of trial %d failed", self.id, s, t.iteration)
                    t.written = s + 1
                    self._halt(ends.status(ends.ERROR, f"agent {self.id} at sample {s}: {type(err).__name__}: {err}"))
                    return
            inbox.pop((t.iteration, s), None)
            t.written = s + 1
            self._progress = time.monotonic()
            code = breach(out[0], out[1], t.traj[s, 3], tb.q_min, tb.q_max, tb.qd_max)
            if code:
                # The plant has diverged, or left its joint limits (a safety stop):
                # this agent completed s samples; the team's trial ends there or
                # before (the coordinator stops the others), and learning takes it
                # as a shorter T_k.
                self._halt(ends.breach(self.id, code, s, self.config.arm, out[0], out[1]))
                return
            if s == t.stop_at:
                break  # the probe: nothing of it is kept
            X[0] = out
            t.s = s + 1
            if t.s < t.stop_at or (t.probe and t.s == t.stop_at):
                self._publish_state()
        self._halt("")

    def _halt(self, cause: str) -> None:
        """Stop stepping (``cause``: why this agent cannot go on, "" if it reached the
        trial's end or was stopped) and tell the coordinator how far it got."""
        t = self.trial
        t.halted = True
        self.bus.publish(keys.agent_halted(self.experiment, self.id), Halted(
            experiment=self.experiment, iteration=t.iteration, agent=self.id, samples=t.s, cause=cause,
            heard=sorted([j, s] for j, s in t.heard.items()),
        ))

    def _finish(self, samples: int | None, status: str) -> None:
        """End the trial after ``samples`` samples (the team's; None: as far as this
        agent got, when there is no team to agree with), learn, checkpoint, report."""
        t, c = self.trial, self.config
        self.trial = None
        keep = t.s if samples is None else min(samples, t.s)
        self.profiles = learned_profiles(c, t.prof, t.prev, samples=keep, written=t.written, status=status)
        self.last_iteration = t.iteration
        if self.checkpoint is not None:
            save_checkpoint(self.checkpoint, Checkpoint(iteration=t.iteration, run=c.run, profiles=self.profiles,
                                                        before=self._before))
        self.bus.publish(keys.agent_report(self.experiment, self.id), trial_report(
            c, iteration=t.iteration, samples=keep, status=status, base=t.base, traj=t.traj, profiles=self.profiles))

    def _drop(self, reason: str) -> None:
        """Refuse a message, counted by reason (logged the first time)."""
        if not self.dropped[reason]:
            log.warning("agent %d: refused a message (%s); counting further ones silently", self.id, reason)
        self.dropped[reason] += 1

