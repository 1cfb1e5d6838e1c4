"""The agent service: one manipulator (plant, controller, learner) behind the bus.

Event-driven: every message that arrives is handled at once, and handling a
message may publish others. Per sample it publishes its state and steps as soon
as it holds its neighbours' states of that same sample; no global barrier.

One class per job: :class:`Inbox` keeps the neighbours' states until their
sample is stepped and refuses what lock-step rules out; :class:`Stepper` steps
one sample of the arm and the law; :class:`Checkpointer` keeps the learned
profiles on disk; :class:`AgentService` runs the trials with them, built from
its configuration slice (:func:`fetch_config` asks the coordinator for it).
"""

from __future__ import annotations

import gc
import logging
import math
import operator
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import (
    AgentConfig, AgentReport, AgentState, End, Ending, Halted, Message, Status, Timing, TrialEnd, TrialStart,
    TrialStop,
)

from .bus import Bus
from .core import arms, ends, kernels, tables
from .core.impedance import split
from .core.law import Profiles, end_trial, extend, hold_start, load_q_filter, q_filter
from .core.pacing import Pacer
from .errors import DilicError
from .storage import Checkpoint, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


def fetch_config(bus: Bus, experiment: str, agent: int, timeout: float) -> AgentConfig | None:
    """Agent ``agent``'s configuration slice, asked of the coordinator; None if no
    answer came within ``timeout`` s. Raises DilicError when the coordinator refuses
    this agent (it says why) or answers with another agent's slice."""
    msg = bus.request(keys.agent_config(experiment, agent), timeout)
    if msg is None:
        return None
    if isinstance(msg, End):
        raise DilicError(msg.reason)
    if not isinstance(msg, AgentConfig) or msg.agent != agent or msg.experiment != experiment:
        raise DilicError(f"agent {agent}: the coordinator sent a configuration for another agent")
    return msg


def resumable(saved: Checkpoint, c: AgentConfig) -> bool:
    """A checkpoint this agent may go on from: of this run, with profiles of its trial length."""
    return saved.run == c.run and saved.profiles.alpha.shape == (c.samples,)


def learned_profiles(c: AgentConfig, prof: Profiles, prev: Profiles, *, samples: int, written: int,
                     status: Ending) -> Profiles:
    """The profiles an agent keeps after a trial that ended with ``status`` after the
    team's ``samples`` (it wrote ``prof`` for ``written`` samples, starting from
    ``prev``): the learning up to ``samples``, Q-filtered; or ``prev`` itself after a
    failed trial when the configuration reverts."""
    if c.revert and status.kind in ends.FAILURES:
        return prev  # what this trial learned drove the arm out: keep the profiles before it
    end_trial(prof, prev, samples=samples, written=written)
    q_filter(prof, samples, c.q_filter.f_q, c.dt)
    if c.hold_start:
        hold_start(prof, samples)
    if c.extend and samples > prev.reach:
        extend(prof, samples)
    prof.reach = max(prev.reach, samples)
    return prof


def trial_report(c: AgentConfig, *, iteration: int, samples: int, status: Ending, base: int, traj: np.ndarray,
                 profiles: Profiles, timing: Timing | None = None) -> AgentReport:
    """The report of one trial: the trajectory ``traj`` (S_k, 5, n) up to ``samples``, and the profiles kept."""
    tr = traj[:samples]
    return AgentReport(
        experiment=c.experiment, iteration=iteration, agent=c.agent, samples=samples, status=status, base=base,
        q=tr[:, 0].copy(), qd=tr[:, 1].copy(), tau_l=tr[:, 2].copy(), tau=tr[:, 3].copy(), delta=tr[:, 4].copy(),
        **profiles.arrays(), timing=timing,
    )


@dataclass
class _Trial:
    iteration: int
    samples: int  # S_k requested
    gains: np.ndarray  # (5, n) Lambda, Gamma, K_F, P, input scale
    rates: np.ndarray  # (11,) this trial's rates and bounds
    ref: np.ndarray  # (S, 3, n) a leader's reference table of this iteration
    prev: Profiles  # the profiles it starts from
    prof: Profiles  # this iteration's, written sample by sample
    X: np.ndarray  # (1 + m, 4, n) own state and gamma_hat, then the neighbours', at sample s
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
    g2: float = 0.0  # sum over the published states of |gamma_hat|^2
    pacer: Pacer | None = None  # a paced trial's periods


def _rms(t: _Trial) -> float:
    """rms |gamma_hat| over the states a trial published so far (sample 0 on)."""
    return math.sqrt(t.g2 / (t.s + 1))


class Inbox:
    """Neighbours' states, by (iteration, sample), until this agent steps that sample.

    Lock-step bounds what a neighbour can send: it needs our state s to step s, so
    it is at most one sample ahead of us, and in a trial we have not started yet it
    can only be at sample 0. Anything else is not from a neighbour: refused, and
    counted by reason (as every refused message of the agent is, in ``dropped``).
    """

    def __init__(self, agent: int, n: int) -> None:
        self.agent, self.n = agent, n
        self.dropped: dict[str, int] = defaultdict(int)  # refused messages, by reason
        self.stragglers = 0  # neighbours' states that came after their trial ended here (expected)
        self._slots: dict[tuple[int, int], dict[int, AgentState]] = defaultdict(dict)

    def drop(self, reason: str) -> None:
        """Refuse a message, counted by reason (logged the first time)."""
        if not self.dropped[reason]:
            log.warning("agent %d: refused a message (%s); counting further ones silently", self.agent, reason)
        self.dropped[reason] += 1

    def offer(self, msg: AgentState, trial: _Trial | None, running: int, last_iteration: int) -> bool:
        """Keep a neighbour's state if lock-step allows it (``running``: the trial this
        agent runs, or expects next); True if kept."""
        n = self.n
        if len(msg.q) != n or len(msg.qd) != n or len(msg.tau_l) != n or len(msg.gamma_hat) != n:
            self.drop(f"state with vectors of the wrong length (the arms have {n} joints)")
            return False
        if msg.iteration < running:
            if msg.iteration == last_iteration:
                self.stragglers += 1  # a neighbour's last states of a trial that ended early here: expected
            else:
                self.drop("state of a finished trial")
            return False
        # An agent between trials may have resumed an older checkpoint: the next trial
        # can be any later one (its start may come after a neighbour's first state).
        if trial is not None and msg.iteration == trial.iteration:
            ok = trial.s <= msg.sample <= trial.s + 1
        elif trial is None:
            ok = msg.iteration >= running and msg.sample == 0
            if ok and len(self._slots) >= 4:  # keep the few latest; junk cannot pile up
                del self._slots[min(self._slots)]
        else:
            ok = msg.iteration == running + 1 and msg.sample == 0
        if not ok:
            self.drop("state out of lock-step (a past or future sample or trial)")
            return False
        slot = self._slots[(msg.iteration, msg.sample)]
        if msg.agent in slot:
            self.drop("a second state for the same sample")
            return False
        slot[msg.agent] = msg
        return True

    def get(self, iteration: int, s: int) -> dict[int, AgentState] | None:
        return self._slots.get((iteration, s))

    def pop(self, iteration: int, s: int) -> None:
        self._slots.pop((iteration, s), None)

    def forget_before(self, iteration: int) -> None:
        for stale in [k for k in self._slots if k[0] < iteration]:
            del self._slots[stale]


class Stepper:
    """One sample of an agent's arm and law: the fused kernel of the paper's arm on its
    own model, or the model's regressor, the compiled law and the plant's step."""

    def __init__(self, c: AgentConfig, tb: tables.AgentTables) -> None:
        self.agent, self.arm, self.tables = c.agent, c.arm, tb
        self.model, self.plant = arms.build(c.arm, c.dt, tb.tab)
        self.fused = c.arm.model == "two_link" and c.arm.plant == "model"
        n, m = tb.n, len(tb.neighbours)
        self.nbr = np.arange(1, 1 + m, dtype=np.int64)  # the neighbours' rows of X
        self.out = np.zeros((4, n))  # the next q, q', tau_l and gamma_hat
        self._work, self._Psi, self._dn = np.zeros((3, 3)), np.zeros((n, self.model.p)), np.zeros(n)

    def step(self, t: _Trial, s: int) -> Ending | None:
        """Sample s of trial t: writes t.traj[s], the profiles at s and :attr:`out`;
        returns None or why the trial cannot go on (a breach of the next state, or the
        model or plant failing: an adapter's driver)."""
        tb, X, prof, out = self.tables, t.X, t.prof, self.out
        if self.fused:
            kernels.two_link_sample(s, X, 0, self.nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab, t.gains, t.rates,
                                    tb.arm, tb.dt, prof.alpha, prof.theta, prof.sigma, prof.r, t.traj, out, self._work)
        else:
            q, qd = X[0, 0], X[0, 1]
            try:
                self.model.regressor(q, qd, self._Psi)
                kernels.law_filter_sample(s, X, 0, self.nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab, t.gains,
                                          t.rates, tb.dt, self._Psi, prof.alpha, prof.theta, prof.sigma, prof.r,
                                          t.traj, out, self._dn)
                self.plant.step(s, q, qd, t.traj[s, 3], out[0], out[1])
            except Exception as err:
                # ends the trial for the team, saying why, as a breach would
                log.exception("agent %d: sample %d of trial %d failed", self.agent, s, t.iteration)
                return ends.status(ends.ERROR, f"agent {self.agent} at sample {s}: {type(err).__name__}: {err}",
                                   agent=self.agent, sample=s)
        code = kernels.breach(out[0], out[1], t.traj[s, 3], tb.q_min, tb.q_max, tb.qd_max)
        # A diverged plant, or one beyond its joint limits (a safety stop): this agent
        # completed s samples; the team's trial ends there or before (the coordinator
        # stops the others), and learning takes it as a shorter T_k.
        return ends.breach(self.agent, code, s, self.arm, out[0], out[1]) if code else None


class Checkpointer:
    """Where an agent keeps its learned profiles after each trial, written atomically
    (``path`` None: nowhere), and from where it resumes them when it starts again."""

    def __init__(self, path: Path | None, agent: int) -> None:
        self.path, self.agent = path, agent

    def resume(self, c: AgentConfig) -> Checkpoint | None:
        """The checkpoint this agent goes on from: of this run, with profiles of its trial length."""
        saved = load_checkpoint(self.path) if self.path is not None else None
        if saved is None:
            return None
        if not resumable(saved, c):
            log.info("agent %d: %s is of another run; starting with fresh profiles", self.agent, self.path)
            return None
        log.info("agent %d: resumed its profiles after trial %d from %s", self.agent, saved.iteration, self.path)
        return saved

    def save(self, run: str, iteration: int, profiles: Profiles, before: Profiles | None) -> None:
        if self.path is not None:
            save_checkpoint(self.path, Checkpoint(iteration=iteration, run=run, profiles=profiles, before=before))


class AgentService:
    """Agent ``config.agent`` of ``config.experiment``, built from its configuration slice.

    ``checkpoint``: where the agent keeps its learned profiles after each trial
    (and from where it resumes them when it starts again).
    """

    def __init__(self, *, config: AgentConfig, bus: Bus, checkpoint: Path | None = None) -> None:
        c = self.config = config
        self.id, self.experiment, self.bus = c.agent, c.experiment, bus
        self.tables = tb = tables.build(c)
        if c.q_filter.f_q > 0:
            load_q_filter()
        self.stepper = Stepper(c, tb)
        self.inbox = Inbox(c.agent, tb.n)
        self.checkpointer = Checkpointer(checkpoint, c.agent)
        self.neighbour_ids = set(tb.neighbours)
        self.trial: _Trial | None = None
        self.ended = False  # the coordinator declared the experiment over
        self._last_rms = 0.0  # rms gamma_hat of the last trial (for the live view)
        self._progress = 0.0  # monotonic time of the last trial start or step (watchdog)
        self.clock_offset: float | None = None  # this host's clock minus the coordinator's [s], if measured
        self._warned = 0  # monotonic time [ns] of the last warning of a missed period (one a second)
        self._tick = 0  # monotonic time [ns] of the pacing loop's last look at a paced trial
        self._warm = False  # the compiled step has run once in this process
        self._row = {j: 1 + k for k, j in enumerate(tb.neighbours)}  # the neighbours' rows of X
        self._state_key = keys.agent_state(self.experiment, self.id)
        self._state_keys = {keys.agent_state(self.experiment, j): j for j in tb.neighbours}
        saved = self.checkpointer.resume(c)
        self.profiles = saved.profiles if saved else Profiles.initial(c.samples, tb.n, self.stepper.model.p)
        self.last_iteration = saved.iteration if saved else 0  # the last trial this agent finished
        self._before = saved.before if saved else None  # the profiles that trial started from
        # The coordinator may not have recorded the last trial: it was lost since, or
        # this process started from a checkpoint. A start of that trial then means
        # "run it again" (a resumed coordinator), from self._before.
        self._unconfirmed = saved is not None
        for key in self._state_keys:
            bus.subscribe(key, self._on_state)
        bus.subscribe(keys.trial_start(self.experiment), self._on_start)
        bus.subscribe(keys.trial_stop(self.experiment), self._on_stop)
        bus.subscribe(keys.trial_end(self.experiment), self._on_trial_end)
        bus.subscribe(keys.end(self.experiment), self._on_end)

    @property
    def leader(self) -> bool:
        return self.tables.leader

    @property
    def dropped(self) -> dict[str, int]:
        """Refused messages, by reason."""
        return self.inbox.dropped

    @property
    def stragglers(self) -> int:
        """Neighbours' states that came after their trial had ended here (expected after an early end)."""
        return self.inbox.stragglers

    # trials

    def _on_start(self, key: str, msg: Message) -> None:
        c = self.config
        if not isinstance(msg, TrialStart) or msg.experiment != self.experiment:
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
        if msg.pace is not None:
            self.trial.pacer = self._pacer(msg.iteration, msg.pace, S_k)
        self.inbox.forget_before(msg.iteration)
        self._progress = time.monotonic()
        self._publish_state()
        self._advance()

    def _pacer(self, iteration: int, pace, samples: int) -> Pacer:
        # t0 is on the coordinator's clock: the hosts' clocks are assumed in sync (chrony, PTP)
        now = time.monotonic_ns()
        t0 = round(pace.t0 * 1e9) - (time.time_ns() - now)
        if t0 < now:
            log.warning("agent %d: trial %d started %.3f ms after its t0 (a slow start message, or this host's "
                        "clock is ahead of the coordinator's)", self.id, iteration, (now - t0) / 1e6)
        if self.stepper.fused and not self._warm:
            # the compiled kernel's first call loads it (10-15 ms here): before t0, on scratch copies
            t = self.trial
            self.stepper.step(replace(t, prof=t.prev.copy(), X=t.X.copy(), traj=t.traj[:1].copy()), 0)
            self._warm = True
        # no collection pauses in a paced trial: what exists now is frozen, nothing is collected until it ends
        gc.freeze()
        gc.disable()
        self._tick = max(now, t0)
        return Pacer(t0, round(pace.period * 1e9), pace.hold, samples)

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
        t = self.trial
        # Between trials, the next one is usually last_iteration + 1; but the last one
        # may run again (a resumed coordinator that never recorded it), and a neighbour
        # may start it before this agent hears the start.
        running = t.iteration if t is not None else self.last_iteration + (0 if self._unconfirmed else 1)
        if not self.inbox.offer(msg, t, running, self.last_iteration):
            return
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
            self._halt(ends.status(ends.TIMEOUT, f"agent {self.id} had no state from agent {self._missing(t)} "
                                   f"for {timeout:g} s at sample {t.s}", agent=self.id, sample=t.s))

    def _missing(self, t: _Trial) -> str:
        """The neighbours whose state of the sample due has not come, as a list for a status."""
        got = self.inbox.get(t.iteration, t.s) or {}
        return ", ".join(str(j) for j in self.tables.neighbours if j not in got)

    def peer_lost(self, agent: int) -> None:
        """A neighbour's process is gone: the running trial stops here."""
        t = self.trial
        if t is not None and not t.halted and agent in self.neighbour_ids:
            self._halt(ends.status(ends.LOST, f"agent {agent}, seen gone by agent {self.id} at sample {t.s}",
                                   agent=agent, sample=t.s))

    def coordinator_lost(self) -> None:
        """The coordinator's process is gone: end the running trial here, keep the
        profiles (checkpointed) and wait for a coordinator to come back."""
        if self.trial is not None:
            log.warning("agent %d: the coordinator is gone; trial %d ends here", self.id, self.trial.iteration)
            self._finish(None, ends.status(ends.STOPPED, "coordinator lost"))
        self._unconfirmed = True

    def _paced(self) -> _Trial | None:
        """The running trial if it is paced and still stepping."""
        t = self.trial
        return t if t is not None and t.pacer is not None and not t.halted else None

    def next_wake(self) -> int | None:
        """When a paced trial's loop must look again (monotonic ns); None: no paced trial running."""
        t = self._paced()
        return None if t is None else t.pacer.next_wake(time.monotonic_ns())

    def pace(self) -> None:
        """A paced trial's tick: step the sample due if its inputs are here; end the
        trial (deadline) if a neighbour's state is later than the hold allows."""
        t = self._paced()
        if t is None:
            return
        self._advance()
        p, now = t.pacer, time.monotonic_ns()
        # after a stall of this agent's own (its loop did not run for two periods), what its
        # neighbours sent meanwhile may not be delivered yet: it judges them a period later
        stalled, self._tick = now - self._tick > 2 * p.period, now
        if not t.halted and not stalled and p.overdue(now):
            self._halt(ends.status(
                ends.DEADLINE, f"agent {self.id} had no state from agent {self._missing(t)} for sample {t.s} "
                f"within {p.hold} periods ({p.hold * p.period / 1e6:g} ms)", agent=self.id, sample=t.s))

    def status(self) -> Status:
        t = self.trial
        return Status(experiment=self.experiment, agent=self.id,
                      iteration=t.iteration if t is not None else self.last_iteration,
                      sample=t.s if t is not None else 0, running=t is not None,
                      refused=sum(self.dropped.values()) + sum(self.bus.refused.values()),
                      gamma_hat_rms=_rms(t) if t is not None else self._last_rms)

    def _publish_state(self) -> None:
        t = self.trial
        q, qd, tl, g = t.X[0].tolist()
        t.g2 += sum(map(operator.mul, g, g))  # for the live view: rms gamma_hat of the trial so far (0.2 us)
        self.bus.publish(self._state_key, AgentState(
            experiment=self.experiment, iteration=t.iteration, sample=t.s, agent=self.id, q=q, qd=qd, tau_l=tl,
            gamma_hat=g,
        ))

    def _advance(self) -> None:
        """Step every sample whose neighbour states are all here, up to the trial's end."""
        t = self.trial
        if t is None or t.halted:
            return
        inbox, row, stepper, out, pacer = self.inbox, self._row, self.stepper, self.stepper.out, t.pacer
        m, X = len(self._row), t.X
        while t.s < t.stop_at or (t.probe and t.s == t.stop_at):
            got = inbox.get(t.iteration, t.s)
            if m and (got is None or len(got) < m):
                return
            if pacer is not None and not pacer.due(time.monotonic_ns()):
                return  # the pacing loop steps it at its time
            s = t.s
            if m:
                for j, msg in got.items():
                    X[row[j]] = (msg.q, msg.qd, msg.tau_l, msg.gamma_hat)
            cause = stepper.step(t, s)
            inbox.pop(t.iteration, s)
            t.written = s + 1
            self._progress = time.monotonic()
            if cause is not None:
                self._halt(cause)
                return
            if s == t.stop_at:
                break  # the probe: nothing of it is kept
            X[0] = out
            t.s = s + 1
            if t.s < t.stop_at or (t.probe and t.s == t.stop_at):
                self._publish_state()
            if pacer is not None:
                self._done(pacer, t)
        self._halt(None)

    def _done(self, pacer: Pacer, t: _Trial) -> None:
        now = time.monotonic_ns()
        pacer.done(now)
        if pacer.last_miss and now - self._warned >= 1_000_000_000:  # warnings: one a second at most
            self._warned = now
            log.warning("agent %d: sample %d of trial %d was done %.3f ms late: %d periods missed (%d in this trial)",
                        self.id, t.s - 1, t.iteration, pacer.last_late / 1e6, pacer.last_miss,
                        pacer.missed)

    def _halt(self, cause: Ending | None) -> None:
        """Stop stepping (``cause``: why this agent cannot go on, None if it reached the
        trial's end or was stopped) and tell the coordinator how far it got."""
        t = self.trial
        t.halted = True
        self.bus.publish(keys.agent_halted(self.experiment, self.id), Halted(
            experiment=self.experiment, iteration=t.iteration, agent=self.id, samples=t.s, cause=cause,
            heard=sorted([j, s] for j, s in t.heard.items()),
        ))

    def _finish(self, samples: int | None, status: Ending) -> None:
        """End the trial after ``samples`` samples (the team's; None: as far as this
        agent got, when there is no team to agree with), learn, checkpoint, report."""
        t, c = self.trial, self.config
        self.trial = None
        if t.pacer is not None:
            gc.unfreeze()
            gc.enable()
        self._last_rms = _rms(t)
        keep = t.s if samples is None else min(samples, t.s)
        self.profiles = learned_profiles(c, t.prof, t.prev, samples=keep, written=t.written, status=status)
        self.last_iteration = t.iteration
        self.checkpointer.save(c.run, t.iteration, self.profiles, self._before)
        timing = t.pacer.timing(self.clock_offset) if t.pacer is not None else None
        self.bus.publish(keys.agent_report(self.experiment, self.id), trial_report(
            c, iteration=t.iteration, samples=keep, status=status, base=t.base, traj=t.traj, profiles=self.profiles,
            timing=timing))

    def _drop(self, reason: str) -> None:
        self.inbox.drop(reason)

