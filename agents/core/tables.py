"""The arrays an agent's compiled kernels read (``dilic.agents.core.kernels``), built once
from its configuration slice. The agent service and the team engine build them
with this one function, so both drive the kernels with the same numbers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dilic.protocol.messages import AgentConfig

from . import arms
from .impedance import ImpedanceGains


@dataclass(frozen=True)
class AgentTables:
    """One agent's constants for a whole run (shapes: see ``kernels``)."""

    n: int  # joints
    samples: int  # S of the nominal trial
    dt: float  # [s]
    neighbours: tuple[int, ...]  # ids j, in the order of w and eps (the slice's)
    degree: float  # d_i + l_i, the sum of the agent's own weights
    w: np.ndarray  # (m,) a_ij
    wg: np.ndarray  # (m,) a_ij of the neighbours nearer a leader, else 0 (gamma_hat's weights)
    eps: np.ndarray  # (m, n) eps_ij [rad]
    lead: np.ndarray  # (1 + n,) [l_i, eps_i0]; zeros for a follower
    reference: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # a leader's q_0, q_0', q_0'' at t_s, each (S, n)
    tab: np.ndarray  # (2S + 1, 2, n) tau_e and d - tau_e at t_h = h dt / 2 [N m]
    arm: np.ndarray  # (6,) two-link constants (zeros for another arm)
    rates: np.ndarray  # (12,) learning rates, bounds, the scale of delta, 1 to learn from gamma_hat, 1: a full D
    input_matrix: np.ndarray | None  # (2n, n) a full input scale D and its inverse, or None
    q_min: np.ndarray  # (n,) joint limits [rad]
    q_max: np.ndarray
    qd_max: np.ndarray  # (n,) [rad/s]
    x0: np.ndarray  # (4, n) the aligned initial state q(0), q'(0), tau_l(0) = 0 (A3), gamma_hat = 0

    @property
    def leader(self) -> bool:
        return self.reference is not None

    def ref(self, gains: ImpedanceGains) -> np.ndarray:
        """A leader's (S, 3, n) q_0, q_0' and r_i = q_0'' + Lambda q_0' (eps constant,
        Lambda' = 0) for this iteration's Lambda; (0, 3, n) for a follower."""
        if self.reference is None:
            return np.zeros((0, 3, self.n))
        q0, q0d, q0dd = self.reference
        return np.ascontiguousarray(np.stack([q0, q0d, q0dd + np.asarray(gains.lam) * q0d], axis=1))


def gains_array(gains: ImpedanceGains, P: list[float], scale: list[float] | None = None,
                matrix: np.ndarray | None = None) -> np.ndarray:
    """(5, n) Lambda, Gamma, K_F, P of one iteration and the input scale D (1: the paper's
    law); (5 + 2n, n) with a full D: ``matrix`` (2n, n), D and its inverse, below."""
    rows = np.array([gains.lam, gains.gam, gains.kf, P, scale if scale is not None else [1.0] * len(P)],
                    dtype=np.float64)
    return rows if matrix is None else np.ascontiguousarray(np.vstack([rows, matrix]))


PATH_STEP = 0.01  # [s] between the poses of an agent's own path where D = M(q) is taken (held between)


def path_step(dt: float, nominal: bool = False) -> int:
    """Samples between the poses where a path's D is taken: along an agent's own path
    PATH_STEP, at least one; along a nominal path (``nominal``) every sample."""
    return 1 if nominal else max(1, round(PATH_STEP / dt))


def path_inertia(pose: np.ndarray, inertia, m: int, full: bool) -> np.ndarray:
    """D along a path, one per block of ``m`` samples: (B, 2n, n) M(pose[s0]) and its
    inverse (``full``), or (B, n) the diagonal of M(pose[s0]), s0 = m b the block's
    first sample. ``inertia``: q -> M(q) (``arms.inertia_function``)."""
    S, n = pose.shape
    out = np.empty((-(-S // m),) + ((2 * n, n) if full else (n,)))
    for b in range(out.shape[0]):
        M = inertia(pose[b * m])
        if full:
            out[b, :n] = M
            out[b, n:] = np.linalg.inv(M)
        else:
            out[b] = np.diagonal(M)
    return out


def path_gains(g: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(B, rows, n): the trial's gains ``g`` (:func:`gains_array`) for each block of a
    path's D (:func:`path_inertia`): its D and D^-1 (a full D, g of 5 + 2n rows) or its
    diagonal (g of 5 rows) in place of the start pose's."""
    out = np.empty((D.shape[0],) + g.shape)
    out[:] = g
    if g.shape[0] == 5:
        out[:, 4] = D
    else:
        out[:, 5:] = D
    return out


def trial_rates(c: AgentConfig, tb: AgentTables, gains: ImpedanceGains, P: list[float]) -> np.ndarray:
    """The rates of one trial: the run's, with alpha_max lowered so that the loop gain
    alpha (P c_i (d_i + l_i) + Lambda) dt stays within ``loop_gain``, and with the
    learning's gains in it, alpha (P c_i (d_i + l_i) + Lambda + eta_sigma + eta_r) dt
    (eta_r for a follower only), within ``loop_total`` (each when set; the slice's
    loop_total is gains.loop_total over the arm's lambda_i already)."""
    rates = tb.rates
    if not (c.loop_gain > 0 or c.loop_total > 0):
        return rates
    k = max(p * rates[9] * tb.degree + lam for p, lam in zip(P, gains.lam))
    out = rates.copy()
    if c.loop_gain > 0:
        out[5] = max(out[4], min(out[5], c.loop_gain / (k * c.dt)))
    if c.loop_total > 0:
        total = k + rates[2] + (rates[3] if c.leader is None else 0.0)  # eta_sigma, and a follower's eta_r
        out[5] = max(out[4], min(out[5], c.loop_total / (total * c.dt)))
    return out


def _input_matrix(D: list[list[float]] | None) -> np.ndarray | None:
    if D is None:
        return None
    D = np.array(D, dtype=np.float64)
    return np.ascontiguousarray(np.vstack([D, np.linalg.inv(D)]))


def build(c: AgentConfig) -> AgentTables:
    S, dt, n = c.samples, c.dt, len(c.initial_q)
    # Known signals on the half-sample grid t_h = h dt / 2, h = 0..2S (RK4 stages).
    times = np.array([(h // 2) * dt + (0.5 * dt if h % 2 else 0.0) for h in range(2 * S + 1)])
    tau_e = c.interaction_force.array(times)
    dist = c.disturbance.array(times)  # the plant's only
    tab = np.ascontiguousarray(np.stack([tau_e, dist - tau_e], axis=1))
    a = c.arm
    arm = arms.two_link_constants(a) if a.model == "two_link" else np.zeros(6)
    reference, lead = None, np.zeros(1 + n)
    if c.leader is not None:
        ts = np.array([s * dt for s in range(S)])
        reference = tuple(c.leader.reference.array(ts, d) for d in (0, 1, 2))
        lead = np.array([c.leader.weight, *c.leader.eps])
    b = c.bounds
    # d_i + l_i; c_i, the scale of delta_i in the law, is 1 / (d_i + l_i) when normalised, else 1
    degree = sum(nb.weight for nb in c.neighbours) + (c.leader.weight if c.leader is not None else 0.0)
    return AgentTables(
        n=n, samples=S, dt=dt, neighbours=tuple(nb.id for nb in c.neighbours), degree=degree,
        w=np.array([nb.weight for nb in c.neighbours], dtype=np.float64),
        wg=np.array([nb.weight if nb.nearer else 0.0 for nb in c.neighbours], dtype=np.float64),
        eps=np.array([nb.eps for nb in c.neighbours], dtype=np.float64).reshape(len(c.neighbours), n),
        lead=lead, reference=reference, tab=tab, arm=arm,
        rates=np.array([c.eta_alpha, c.eta_theta, c.eta_sigma, c.eta_r, b.alpha_min, b.alpha_max, b.theta, b.sigma, b.r,
                        1.0 / degree if c.normalise else 1.0, 1.0 if c.estimate else 0.0,
                        1.0 if c.input_matrix is not None else 0.0], dtype=np.float64),
        input_matrix=_input_matrix(c.input_matrix),
        q_min=np.array(a.q_min, dtype=np.float64), q_max=np.array(a.q_max, dtype=np.float64),
        qd_max=np.array(a.qd_max, dtype=np.float64),
        x0=np.array([c.initial_q, c.initial_qd, [0.0] * n, [0.0] * n], dtype=np.float64),
    )
