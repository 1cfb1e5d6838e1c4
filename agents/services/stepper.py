"""One sample of an agent's arm and law."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from dilic.protocol.messages import AgentConfig, Ending

from ..core import arms, ends, kernels, tables

if TYPE_CHECKING:
    from .runner import Trial

log = logging.getLogger(__name__)


class Stepper:
    """One sample of an agent's arm and law: the fused kernel of the paper's arm on its
    own model, or the model's regressor, the compiled law and the plant's step."""

    def __init__(self, c: AgentConfig, tb: tables.AgentTables) -> None:
        self.agent, self.arm, self.tables = c.agent, c.arm, tb
        self.model, self.plant = arms.build(c.arm, c.dt, tb.tab)
        if c.arm.plant == "ros2":  # the transport's: a robot behind ROS 2
            from ..transport.ros2_plant import Ros2Plant

            self.plant = Ros2Plant(c.arm.ros2, self.model.joints, c.dt, c.agent)
        self.fused = c.arm.model == "two_link" and c.arm.plant == "model"
        n, m = tb.n, len(tb.neighbours)
        self.nbr = np.arange(1, 1 + m, dtype=np.int64)  # the neighbours' rows of X
        self.out = np.zeros((4, n))  # the next q, q', tau_l and gamma_hat
        self._work, self._Psi, self._dn = np.zeros((5, 3)), np.zeros((n, self.model.p)), np.zeros((3, n))
        self._unprepared: Exception | None = None  # why the last prepare failed, raised at sample 0

    def prepare(self) -> None:
        """Bring the arm to the next trial's start before it starts, if its plant moves
        there itself (a robot behind ROS 2); the others start from it at sample 0. A
        failure is kept, not raised here (outside a trial, before the report): the next
        trial ends at its sample 0 as an error naming it."""
        prepare = getattr(self.plant, "prepare", None)
        if prepare is None:
            return
        try:
            prepare(self.tables.x0[0], self.tables.x0[1])
        except Exception as err:
            log.warning("agent %d: the arm's way to the next trial's start failed: %s", self.agent, err)
            self._unprepared = err
        else:
            self._unprepared = None

    def step(self, t: Trial, s: int) -> Ending | None:
        """Sample s of trial t: writes t.traj[s], the profiles at s and :attr:`out`;
        returns None or why the trial cannot go on (a breach of the next state, or the
        model or plant failing: an adapter's driver)."""
        tb, X, prof, out = self.tables, t.X, t.prof, self.out
        gains = t.gains[s // t.gstep] if t.gstep else t.gains  # along a path: this sample's D
        if self.fused:
            kernels.two_link_sample(s, X, 0, self.nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab, gains, t.rates,
                                    tb.arm, tb.dt, prof.alpha, prof.theta, prof.sigma, prof.r, t.traj, out, self._work)
        else:
            q, qd = X[0, 0], X[0, 1]
            try:
                if s == 0 and self._unprepared is not None:
                    err, self._unprepared = self._unprepared, None
                    raise err
                self.model.regressor(q, qd, self._Psi)
                kernels.law_filter_sample(s, X, 0, self.nbr, tb.w, tb.wg, tb.eps, tb.lead, t.ref, tb.tab, gains,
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
