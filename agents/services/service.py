"""The agent service: one manipulator (plant, controller, learner) behind the bus.

Event-driven: every message that arrives is handled at once, and handling a
message may publish others. Per sample it publishes its state and steps as soon
as it holds its neighbours' states of that same sample; no global barrier.

One class per job: :class:`~.inbox.Inbox` keeps the neighbours' states until their
sample is stepped and refuses what lock-step rules out; :class:`~.stepper.Stepper`
steps one sample of the arm and the law; :class:`~.checkpointer.Checkpointer` keeps
the learned profiles on disk; :class:`~.runner.TrialRunner` runs a trial from its
start to its report; :class:`AgentService` takes the bus's messages to them and
supervises the trial (watchdog, lost peers, pacing), built from its configuration
slice (:func:`fetch_config` asks the coordinator for it).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

from dilic.protocol import keys
from dilic.protocol.codec import encode
from dilic.protocol.messages import (
    NOT_THIS_START, AgentConfig, AgentState, End, Message, Status, TrialEnd, TrialStart, TrialStop,
)

from ..core import ends, tables
from ..core.impedance import split
from ..core.law import Profiles, load_q_filter
from ..errors import ConfigError, DilicError
from ..transport.bus import Bus
from .checkpointer import Checkpointer
from .inbox import Inbox
from .runner import Trial, TrialRunner
from .stepper import Stepper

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


def state_limit(experiment: str, n: int) -> int:
    """The largest state a neighbour can send [bytes]: n joints, the largest numbers (a
    state of the paper's arm is about 200 bytes; anything longer is refused undecoded)."""
    top = 2 ** 64 - 1
    return len(encode(AgentState(experiment=experiment, iteration=top, nonce=top, sample=top, agent=top, q=[0.1] * n,
                                 qd=[0.1] * n, tau_l=[0.1] * n, gamma_hat=[0.1] * n, tau=[0.1] * n))) + 16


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
        self.runner = TrialRunner(c, tb, bus, self.stepper, self.inbox, Checkpointer(checkpoint, c.agent))
        self.neighbour_ids = set(tb.neighbours)
        self.ended = False  # the coordinator declared the experiment over
        self._state_keys = {keys.agent_state(self.experiment, j): j for j in tb.neighbours}
        for key in self._state_keys:
            bus.subscribe(key, self._on_state, limit=state_limit(self.experiment, tb.n))
        bus.subscribe(keys.trial_start(self.experiment), self._on_start)
        bus.subscribe(keys.trial_stop(self.experiment), self._on_stop)
        bus.subscribe(keys.trial_end(self.experiment), self._on_trial_end)
        bus.subscribe(keys.end(self.experiment), self._on_end)

    @property
    def leader(self) -> bool:
        return self.tables.leader

    @property
    def trial(self) -> Trial | None:
        """The running trial (None between trials)."""
        return self.runner.trial

    @property
    def profiles(self) -> Profiles:
        """The learned profiles the next trial starts from."""
        return self.runner.profiles

    @property
    def last_iteration(self) -> int:
        """The last trial this agent finished."""
        return self.runner.last_iteration

    @last_iteration.setter
    def last_iteration(self, k: int) -> None:
        self.runner.last_iteration = k

    @property
    def clock_offset(self) -> float | None:
        """This host's clock minus the coordinator's [s], if measured (a paced trial reports it)."""
        return self.runner.clock_offset

    @clock_offset.setter
    def clock_offset(self, offset: float | None) -> None:
        self.runner.clock_offset = offset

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
        if not isinstance(msg, TrialStart) or msg.experiment != self.experiment:
            self._drop("not a trial start of this experiment")
            return
        fault = self._start_fault(msg)
        if fault is not None:
            self._drop(f"a trial start {fault}")
            return
        t = self.trial
        if t is not None:
            if msg.iteration == t.iteration and msg.nonce == t.nonce:
                return  # a repeat of the running trial's start
            again = " (started again)" if msg.iteration == t.iteration else ""
            self.runner.finish(None, ends.status(ends.STOPPED, f"superseded by trial {msg.iteration}{again}"))
        self.runner.begin(msg)

    def _start_fault(self, msg: TrialStart) -> str | None:
        """What in a trial start this agent cannot run (it would fail in the law), or None."""
        n, c = self.tables.n, self.config
        if msg.dt != c.dt or msg.nominal != c.samples or msg.samples > c.samples:
            return f"whose dt or trial length is not this run's (dt = {c.dt:g} s, S = {c.samples})"
        if not len(msg.M_d) == len(msg.C_d) == len(msg.K_d) == len(msg.P) == n:
            return f"whose impedance or P is not of {n} joints"
        try:
            split(msg.M_d, msg.C_d, msg.K_d)
        except ConfigError:
            return "whose impedance the law cannot use (M_d <= 0, or complex roots)"
        pace = msg.pace
        if pace is not None and not (math.isfinite(pace.t0) and pace.t0 < 1e11 and 1e-6 <= pace.period <= 60.0
                                     and pace.hold <= 1_000_000):
            return "whose pace is not a time, a period and a hold"
        return None

    def _on_stop(self, key: str, msg: Message) -> None:
        if not isinstance(msg, TrialStop) or msg.experiment != self.experiment:
            self._drop("not a trial stop of this experiment")
            return
        t = self.trial
        if t is not None and msg.iteration == t.iteration and msg.nonce != t.nonce:
            self._drop(NOT_THIS_START.format("trial stop"))
            return
        if t is not None and msg.iteration == t.iteration and not t.halted:
            if msg.at_sample is None:
                t.stop_at, t.probe = min(t.stop_at, t.s), False
            elif msg.at_sample < t.stop_at:
                t.stop_at, t.probe = msg.at_sample, True
            self.runner.advance()

    def _on_trial_end(self, key: str, msg: Message) -> None:
        if not isinstance(msg, TrialEnd) or msg.experiment != self.experiment:
            self._drop("not a trial end of this experiment")
            return
        t = self.trial
        if t is not None and msg.iteration == t.iteration:
            if msg.nonce != t.nonce:
                self._drop(NOT_THIS_START.format("trial end"))
                return
            if msg.samples > t.samples:
                self._drop("a trial end past the trial's samples")
                return
            self.runner.finish(msg.samples, msg.status, next_trial=True)

    def _on_state(self, key: str, msg: Message) -> None:
        if not isinstance(msg, AgentState):
            self._drop("not a state on a state key")
            return
        if msg.agent != self._state_keys.get(key) or msg.experiment != self.experiment:
            self._drop("state whose agent or experiment does not match its key")
            return
        t, r = self.trial, self.runner
        # Between trials, the next one is usually last_iteration + 1; but the last one
        # may run again (a resumed coordinator that never recorded it), and a neighbour
        # may start it before this agent hears the start.
        running = t.iteration if t is not None else r.last_iteration + (0 if r.unconfirmed else 1)
        if not self.inbox.offer(msg, t, running, r.last_iteration):
            return
        if t is not None and msg.iteration == t.iteration:
            t.heard[msg.agent] = msg.sample
        r.advance()

    def _on_end(self, key: str, msg: Message) -> None:
        if not isinstance(msg, End) or msg.experiment != self.experiment:
            self._drop("not an end of this experiment")
            return
        if self.trial is not None:
            self.runner.finish(None, ends.status(ends.STOPPED, "experiment ended"))
        self.ended = True

    # supervision, called by a networked agent's loop (never in the in-process simulation)

    def check_watchdog(self, now: float, timeout: float) -> None:
        """End the running trial if no sample could be stepped for ``timeout`` s."""
        t = self.trial
        if t is not None and not t.halted and now - self.runner.progress > timeout:
            self.runner.halt(ends.status(ends.TIMEOUT, f"agent {self.id} had no state from agent {self._missing(t)} "
                                         f"for {timeout:g} s at sample {t.s}", agent=self.id, sample=t.s))

    def _missing(self, t: Trial) -> str:
        """The neighbours whose state of the sample due has not come, as a list for a status."""
        got = self.inbox.get(t.iteration, t.s, t.nonce) or {}
        return ", ".join(str(j) for j in self.tables.neighbours if j not in got)

    def resend_report(self, now: float, after: float = 5.0) -> bool:
        """Between trials: publish the last trial's report again when no trial has started
        for ``after`` s since it was sent, then after twice as long, up to a minute (the
        coordinator starts no trial before it has every report, so a report lost on the way
        would hold the team for good). True if sent again."""
        r = self.runner
        if self.trial is not None or self.ended or r.report is None:
            return False
        wait = min(after * 2 ** r.resends, 60.0)
        if now - r.reported_at < wait:
            return False
        self.bus.publish(keys.agent_report(self.experiment, self.id), r.report)
        r.reported_at, r.resends = now, r.resends + 1
        log.info("agent %d: no trial started %.0f s after trial %d's report: sent it again", self.id, wait,
                 r.report.iteration)
        return True

    def peer_lost(self, agent: int) -> None:
        """A neighbour's process is gone: the running trial stops here."""
        t = self.trial
        if t is not None and not t.halted and agent in self.neighbour_ids:
            self.runner.halt(ends.status(ends.LOST, f"agent {agent}, seen gone by agent {self.id} at sample {t.s}",
                                         agent=agent, sample=t.s))

    def coordinator_lost(self) -> None:
        """The coordinator's process is gone: end the running trial here, keep the
        profiles (checkpointed) and wait for a coordinator to come back."""
        if self.trial is not None:
            log.warning("agent %d: the coordinator is gone; trial %d ends here", self.id, self.trial.iteration)
            self.runner.finish(None, ends.status(ends.STOPPED, "coordinator lost"))
        self.runner.unconfirmed = True

    def _paced(self) -> Trial | None:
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
        t, r = self._paced(), self.runner
        if t is None:
            return
        r.advance()
        p, now = t.pacer, time.monotonic_ns()
        # after a stall of this agent's own (its loop, or its whole process, did not run for
        # two periods), what its neighbours sent meanwhile may not be delivered yet, and the
        # transport's threads were stalled with it: it judges them only once the hold has
        # passed again since it came back (a neighbour that waited on it meanwhile has said
        # so by then, naming the right agent)
        if now - r.tick > 2 * p.period:
            r.resumed, r.stall = now, (now - r.tick, t.s)
        r.tick = now
        back = now - r.resumed <= p.hold * p.period
        if not t.halted and not back and p.overdue(now):
            if r.stall[0] > p.hold * p.period:
                # a stall of its own longer than the hold, in this trial: its neighbours have ended
                # the trial on it by the same rule, and the one it lacks most likely stopped there
                # (the trial's stop had not reached this agent within the hold after it came back):
                # the stall is the cause, and the text says it first
                text = (f"agent {self.id} stalled for {r.stall[0] / 1e6:.0f} ms at sample {r.stall[1]} (its own loop "
                        f"did not run), then had no state from agent {self._missing(t)} for sample {t.s} within "
                        f"{p.hold} periods ({p.hold * p.period / 1e6:g} ms)")
            else:
                text = (f"agent {self.id} had no state from agent {self._missing(t)} for sample {t.s} "
                        f"within {p.hold} periods ({p.hold * p.period / 1e6:g} ms)")
            r.halt(ends.status(ends.DEADLINE, text, agent=self.id, sample=t.s))

    def status(self) -> Status:
        t = self.trial
        return Status(experiment=self.experiment, agent=self.id,
                      iteration=t.iteration if t is not None else self.last_iteration,
                      sample=t.s if t is not None else 0, running=t is not None,
                      refused=sum(self.dropped.values()) + sum(self.bus.refused.values()),
                      gamma_hat_rms=t.rms() if t is not None else self.runner.last_rms)

    def _drop(self, reason: str) -> None:
        self.inbox.drop(reason)
