"""An agent's inbox: its neighbours' states of lock-step, kept until their sample is stepped."""

from __future__ import annotations

import logging
from collections import defaultdict
from typing import TYPE_CHECKING

from dilic.protocol.messages import NOT_THIS_START, AgentState

if TYPE_CHECKING:
    from .runner import Trial

log = logging.getLogger(__name__)


class Inbox:
    """Neighbours' states, by (iteration, sample), until this agent steps that sample.

    Lock-step bounds what a neighbour can send: it needs our state s to step s, so
    it is at most one sample ahead of us, and in a trial we have not started yet it
    can only be at sample 0. Anything else is not from a neighbour: refused, and
    counted by reason (as every refused message of the agent is, in ``dropped``).

    A state carries its trial start's nonce. One of the running trial must carry
    that trial's; one that comes before its trial started here is kept under the
    nonce it claims, and used only if the start brings that nonce (the others are
    refused when the trial steps past sample 0). So what a session that did not see
    the start sent, or a recording replayed, is never stepped with.
    """

    def __init__(self, agent: int, n: int) -> None:
        self.agent, self.n = agent, n
        self.dropped: dict[str, int] = defaultdict(int)  # refused messages, by reason
        self.stragglers = 0  # neighbours' states that came after their trial ended here (expected)
        self._slots: dict[tuple[int, int, int], dict[int, AgentState]] = defaultdict(dict)  # (k, s, nonce)

    def drop(self, reason: str) -> None:
        """Refuse a message, counted by reason (logged the first time)."""
        if not self.dropped[reason]:
            log.warning("agent %d: refused a message (%s); counting further ones silently", self.agent, reason)
        self.dropped[reason] += 1

    def offer(self, msg: AgentState, trial: Trial | None, running: int, last_iteration: int) -> bool:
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
            if msg.nonce != trial.nonce:
                self.drop(NOT_THIS_START.format("state"))
                return False
            ok = trial.s <= msg.sample <= trial.s + 1
        elif trial is None:
            ok = msg.iteration >= running and msg.sample == 0
            if ok and len(self._slots) >= 8:  # keep the few latest; junk cannot pile up
                del self._slots[min(self._slots)]
        else:
            ok = msg.iteration == running + 1 and msg.sample == 0
        if not ok:
            self.drop("state out of lock-step (a past or future sample or trial)")
            return False
        slot = self._slots[(msg.iteration, msg.sample, msg.nonce)]
        if msg.agent in slot:
            self.drop("a second state for the same sample")
            return False
        slot[msg.agent] = msg
        return True

    def get(self, iteration: int, s: int, nonce: int) -> dict[int, AgentState] | None:
        return self._slots.get((iteration, s, nonce))

    def pop(self, iteration: int, s: int, nonce: int) -> None:
        """Sample s of the running trial is stepped: forget its states, and refuse those
        kept for it under another nonce (they came before the start; it did not bring it)."""
        self._slots.pop((iteration, s, nonce), None)
        for other in [k for k in self._slots if k[:2] == (iteration, s)]:
            for _ in self._slots.pop(other):
                self.drop(NOT_THIS_START.format("state"))

    def forget_before(self, iteration: int) -> None:
        for stale in [k for k in self._slots if k[0] < iteration]:
            del self._slots[stale]
