"""An agent's trials, from their start to their report: the learned profiles they
start from and keep, the samples stepped as their inputs come (or at their time, in
a paced trial), the halt, the learning at the end, the checkpoint and the report."""

from __future__ import annotations

import gc
import logging
import math
import operator
import time
from dataclasses import dataclass, field, replace

import numpy as np

from dilic.protocol import keys
from dilic.protocol.messages import AgentConfig, AgentReport, AgentState, Ending, Halted, Timing, TrialStart

from ..core import arms, ends, tables
from ..core.impedance import split
from ..core.law import Profiles, end_trial, extend, hold_hops, hold_start, q_filter, start_line
from ..core.pacing import Pacer
from ..transport.bus import Bus
from .checkpointer import Checkpointer
from .inbox import Inbox
from .stepper import Stepper

log = logging.getLogger(__name__)


def learned_profiles(c: AgentConfig, prof: Profiles, prev: Profiles, *, samples: int, written: int,
                     status: Ending, q: np.ndarray | None = None) -> Profiles:
    """The profiles an agent keeps after a trial that ended with ``status`` after the
    team's ``samples`` (it wrote ``prof`` for ``written`` samples, starting from
    ``prev``; ``q``: its poses at each sample, (>= samples, n)): the learning up to
    ``samples``, Q-filtered, and the pose of those samples (``input_path``); or ``prev``
    itself after a failed trial when the configuration reverts."""
    if c.revert and status.kind in ends.FAILURES:
        return prev  # what this trial learned drove the arm out: keep the profiles before it
    if prof.pose is not None and q is not None and not c.path_nominal:
        prof.pose[:samples] = q[:samples]
    end_trial(prof, prev, samples=samples, written=written)
    q_filter(prof, samples, c.q_filter.f_q, c.dt)
    if c.hold_start:
        hold_start(prof, samples)
    if c.start_line > 0:
        start_line(prof, samples, round(c.start_line / c.dt), c.bounds.theta)
    if c.hold_hops > 0:
        hold_hops(prof, samples, c.hold_hops)
    if c.extend and samples > prev.reach:
        extend(prof, samples)
    prof.reach = max(prev.reach, samples)
    return prof


def nominal_path(tb: tables.AgentTables) -> np.ndarray:
    """A leader's nominal path q_0(t_s) + eps_i0 at every sample (S, n), from its tables."""
    return tb.reference[0] + tb.lead[1:]


def initial_profiles(c: AgentConfig, p: int, tb: tables.AgentTables) -> Profiles:
    """An agent's profiles before its first trial (``p`` its model's parameters): with
    ``input_path``, its start pose at every sample, or with ``path_nominal`` (a leader)
    its nominal path q_0(t_s) + eps_i0, which it keeps."""
    prof = Profiles.initial(c.samples, len(c.initial_q), p, c.theta0, c.initial_q if c.input_path else None)
    if c.path_nominal:
        prof.pose[:] = nominal_path(tb)
    return prof


def path_scale(c: AgentConfig, pose: np.ndarray, inertia) -> np.ndarray:
    """D along the agent's path (``c.input_path``), one per block of
    :func:`tables.path_step` samples, from ``pose`` through ``inertia`` (q -> M(q))."""
    return tables.path_inertia(pose, inertia, tables.path_step(c.dt, c.path_nominal), c.input_matrix is not None)


def trial_gains(c: AgentConfig, tb: tables.AgentTables, gains, P: list[float],
                path: np.ndarray | None) -> tuple[np.ndarray, int]:
    """The law's gains of one trial and their block length: (5 [+ 2n], n) and 0, or
    with the input scale along the path (``c.input_path``) one per block of m samples,
    (B, 5 [+ 2n], n) and m, D from ``path`` (:func:`path_scale`)."""
    g = tables.gains_array(gains, P, c.input_scale, tb.input_matrix)
    if not c.input_path:
        return g, 0
    return tables.path_gains(g, path), tables.path_step(c.dt, c.path_nominal)


class PathScale:
    """An agent's D along its path for each trial (``c.input_path``): from its pose of
    the last trials, or along its nominal path (``c.path_nominal``, a leader's), which
    never moves: computed once, here, before any trial starts."""

    def __init__(self, c: AgentConfig, tb: tables.AgentTables, inertia) -> None:
        if c.path_nominal and not (c.input_path and tb.leader):
            raise ValueError(f"agent {c.agent}: path_nominal needs input_path and a leader's reference "
                             f"(the coordinator gives it to leaders only)")
        self.config, self.inertia = c, inertia
        self._nominal = path_scale(c, nominal_path(tb), inertia) if c.path_nominal else None

    def __call__(self, pose: np.ndarray | None) -> np.ndarray | None:
        c = self.config
        if not c.input_path:
            return None
        return self._nominal if c.path_nominal else path_scale(c, pose, self.inertia)


def trial_report(c: AgentConfig, *, iteration: int, nonce: int, samples: int, status: Ending, base: int, traj: np.ndarray,
                 profiles: Profiles, timing: Timing | None = None) -> AgentReport:
    """The report of one trial: the trajectory ``traj`` (S_k, 5, n) up to ``samples``, and the profiles kept."""
    tr = traj[:samples]
    return AgentReport(
        experiment=c.experiment, iteration=iteration, nonce=nonce, agent=c.agent, samples=samples, status=status, base=base,
        q=tr[:, 0].copy(), qd=tr[:, 1].copy(), tau_l=tr[:, 2].copy(), tau=tr[:, 3].copy(), delta=tr[:, 4].copy(),
        **profiles.arrays(), timing=timing,
    )


@dataclass
class Trial:
    """One trial as this agent runs it."""

    iteration: int
    nonce: int  # its start's: every message of the trial carries it
    samples: int  # S_k requested
    gains: np.ndarray  # (5 [+ 2n], n) Lambda, Gamma, K_F, P, input scale [, D, D^-1]; (B, ...) along a path
    rates: np.ndarray  # (12,) this trial's rates and bounds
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
    gstep: int = 0  # along a path: samples per block of gains (sample s uses gains[s // gstep]); 0: one for all

    def rms(self) -> float:
        """rms |gamma_hat| over the states the trial published so far (sample 0 on)."""
        return math.sqrt(self.g2 / (self.s + 1))


class TrialRunner:
    """Agent ``config.agent``'s trials on ``bus``: :meth:`begin` a trial, :meth:`advance`
    it as its neighbours' states come into ``inbox``, :meth:`halt` it, and :meth:`finish`
    it once the team agrees on its end (learn, checkpoint, report)."""

    def __init__(self, c: AgentConfig, tb: tables.AgentTables, bus: Bus, stepper: Stepper, inbox: Inbox,
                 checkpointer: Checkpointer) -> None:
        self.config, self.tables, self.bus = c, tb, bus
        self.id, self.experiment = c.agent, c.experiment
        self.stepper, self.inbox, self.checkpointer = stepper, inbox, checkpointer
        self.trial: Trial | None = None
        self.last_rms = 0.0  # rms gamma_hat of the last trial (for the live view)
        self.progress = 0.0  # monotonic time of the last trial start or step (watchdog)
        self.clock_offset: float | None = None  # this host's clock minus the coordinator's [s], if measured
        self._warned = 0  # monotonic time [ns] of the last warning of a missed period (one a second)
        self.tick = 0  # monotonic time [ns] of the pacing loop's last look at a paced trial
        self.resumed = 0  # ... and of its first look after a stall of its own (0: none yet)
        self.stall = (0, -1)  # that stall: how long [ns], and the sample it held the agent at
        self._warm = False  # the compiled step has run once in this process
        # the last trial's report, kept until the next trial starts: sent again while no start
        # comes (a report lost on the way holds the coordinator, which waits for every one)
        self.report: AgentReport | None = None
        self.reported_at, self.resends = 0.0, 0
        self._row = {j: 1 + k for k, j in enumerate(tb.neighbours)}  # the neighbours' rows of X
        self._state_key = keys.agent_state(self.experiment, self.id)
        saved = checkpointer.resume(c)
        self.profiles = saved.profiles if saved else initial_profiles(c, stepper.model.p, tb)
        self._path = PathScale(c, tb, arms.inertia_function(c.arm, stepper.model if c.arm.model == "urdf" else None)
                               if c.input_path else None)
        self.last_iteration = saved.iteration if saved else 0  # the last trial this agent finished
        self._before = saved.before if saved else None  # the profiles that trial started from
        # The coordinator may not have recorded the last trial: it was lost since, or
        # this process started from a checkpoint. A start of that trial then means
        # "run it again" (a resumed coordinator), from self._before.
        self.unconfirmed = saved is not None

    def begin(self, msg: TrialStart) -> None:
        """Start trial ``msg.iteration`` (after any running one was finished): its first state goes out."""
        c = self.config
        if msg.iteration == self.last_iteration and self.unconfirmed and self._before is not None:
            # a resumed coordinator that never recorded this trial runs it again
            log.warning("agent %d: trial %d runs again (the coordinator did not record it); "
                        "learning restarts from the profiles before it", self.id, msg.iteration)
            self.profiles, self.last_iteration = self._before, msg.iteration - 1
        if msg.iteration <= self.last_iteration:
            self.inbox.drop("start of a finished trial")
            return
        if msg.iteration > self.last_iteration + 1:
            log.warning("agent %d: trial %d starts from the profiles of trial %d (no checkpoint of this run after it)",
                        self.id, msg.iteration, self.last_iteration)
        self.unconfirmed = False
        self.report = None
        self._before = self.profiles
        gains = split(msg.M_d, msg.C_d, msg.K_d)
        S_k = min(msg.samples, c.samples)
        tb = self.tables
        X = np.zeros((1 + len(tb.neighbours), 4, tb.n))
        X[0] = tb.x0  # every trial starts from the aligned initial state (A3), tau_l(0) = 0
        g, gstep = trial_gains(c, tb, gains, msg.P, self._path(self.profiles.pose))
        self.trial = Trial(
            iteration=msg.iteration, nonce=msg.nonce, samples=S_k, base=self.last_iteration,
            gains=g, gstep=gstep, rates=tables.trial_rates(c, tb, gains, msg.P), ref=tb.ref(gains),
            prev=self.profiles, prof=self.profiles.copy(), X=X, traj=np.zeros((S_k, 5, tb.n)), stop_at=S_k,
        )
        if msg.pace is not None:
            self.trial.pacer = self._pacer(msg.iteration, msg.pace, S_k)
        self.inbox.forget_before(msg.iteration)
        self.progress = time.monotonic()
        self._publish_state()
        self.advance()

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
        self.tick, self.resumed, self.stall = max(now, t0), 0, (0, -1)
        return Pacer(t0, round(pace.period * 1e9), pace.hold, samples)

    def _publish_state(self) -> None:
        t = self.trial
        q, qd, tl, g = t.X[0].tolist()
        t.g2 += sum(map(operator.mul, g, g))  # for the live view: rms gamma_hat of the trial so far (0.2 us)
        self.bus.publish(self._state_key, AgentState(
            experiment=self.experiment, iteration=t.iteration, nonce=t.nonce, sample=t.s, agent=self.id, q=q, qd=qd,
            tau_l=tl, gamma_hat=g, tau=t.traj[t.s - 1, 3].tolist() if t.s else [],
        ))

    def advance(self) -> None:
        """Step every sample whose neighbour states are all here, up to the trial's end."""
        t = self.trial
        if t is None or t.halted:
            return
        inbox, row, stepper, out, pacer = self.inbox, self._row, self.stepper, self.stepper.out, t.pacer
        m, X = len(self._row), t.X
        while t.s < t.stop_at or (t.probe and t.s == t.stop_at):
            got = inbox.get(t.iteration, t.s, t.nonce)
            if m and (got is None or len(got) < m):
                return
            if pacer is not None and not pacer.due(time.monotonic_ns()):
                return  # the pacing loop steps it at its time
            s = t.s
            if m:
                for j, msg in got.items():
                    X[row[j]] = (msg.q, msg.qd, msg.tau_l, msg.gamma_hat)
            cause = stepper.step(t, s)
            inbox.pop(t.iteration, s, t.nonce)
            t.written = s + 1
            self.progress = time.monotonic()
            if cause is not None:
                self.halt(cause)
                return
            if s == t.stop_at:
                break  # the probe: nothing of it is kept
            X[0] = out
            t.s = s + 1
            if t.s < t.stop_at or (t.probe and t.s == t.stop_at):
                self._publish_state()
            if pacer is not None:
                self._done(pacer, t)
        self.halt(None)

    def _done(self, pacer: Pacer, t: Trial) -> None:
        now = time.monotonic_ns()
        pacer.done(now)
        if pacer.last_miss and now - self._warned >= 1_000_000_000:  # warnings: one a second at most
            self._warned = now
            log.warning("agent %d: sample %d of trial %d was done %.3f ms late: %d periods missed (%d in this trial)",
                        self.id, t.s - 1, t.iteration, pacer.last_late / 1e6, pacer.last_miss,
                        pacer.missed)

    def halt(self, cause: Ending | None) -> None:
        """Stop stepping (``cause``: why this agent cannot go on, None if it reached the
        trial's end or was stopped) and tell the coordinator how far it got."""
        t = self.trial
        t.halted = True
        self.bus.publish(keys.agent_halted(self.experiment, self.id), Halted(
            experiment=self.experiment, iteration=t.iteration, nonce=t.nonce, agent=self.id, samples=t.s, cause=cause,
            heard=sorted([j, s] for j, s in t.heard.items()),
        ))

    def finish(self, samples: int | None, status: Ending, *, next_trial: bool = False) -> None:
        """End the trial after ``samples`` samples (the team's; None: as far as this
        agent got, when there is no team to agree with), learn, checkpoint, report.
        ``next_trial``: another trial follows, the arm goes to its start before the report
        (the coordinator starts no trial before every report is in)."""
        t, c = self.trial, self.config
        self.trial = None
        if t.pacer is not None:
            gc.unfreeze()
            gc.enable()
        self.last_rms = t.rms()
        keep = t.s if samples is None else min(samples, t.s)
        self.profiles = learned_profiles(c, t.prof, t.prev, samples=keep, written=t.written, status=status,
                                         q=t.traj[:, 0])
        self.last_iteration = t.iteration
        self.checkpointer.save(c.run, t.iteration, self.profiles, self._before)
        if next_trial:
            self.stepper.prepare()
        timing = t.pacer.timing(self.clock_offset) if t.pacer is not None else None
        self.report = trial_report(c, iteration=t.iteration, nonce=t.nonce, samples=keep, status=status, base=t.base,
                                   traj=t.traj, profiles=self.profiles, timing=timing)
        self.bus.publish(keys.agent_report(self.experiment, self.id), self.report)
        self.reported_at, self.resends = time.monotonic(), 0
