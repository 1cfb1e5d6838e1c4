"""The law and filter step as plain Python floats: the written-out n = 2 version
that ran before the compiled kernels (commit 813f347), kept as an oracle, with
the plain-float plant of ``dilic.agents.core.plant``.

``tests/test_kernels.py`` checks that the compiled kernels give the same bits as
these expressions, and ``benchmarks/step.py`` measures them as the old path. Not
used by the product.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass


import numpy as np

from dilic.agents.core.impedance import ImpedanceGains
from dilic.agents.core.law import Profiles
from dilic.agents.core.plant import Simulator, regressor  # noqa: F401 (the plain-float plant, kept in the product as the readable model)

Vec = list[float]
State = tuple[Vec, Vec, Vec]
Regressor = Callable[[Vec, Vec], list[Vec]]


@dataclass(frozen=True)
class LawParams:
    """Gains, rates and bounds of the law (section 5)."""

    P: tuple[float, ...]  # diagonal of P (n,)
    eta_alpha: float = 0.1
    eta_theta: float = 0.1
    eta_sigma: float = 0.1
    eta_r: float = 10.0
    alpha_min: float = 0.1
    alpha_max: float = 20.0
    theta_bound: float = 20.0
    sigma_bound: float = 20.0
    r_bound: float = 50.0


@dataclass(frozen=True)
class Link:
    """What agent i knows of one neighbour j."""

    id: int  # j
    weight: float  # a_ij > 0
    eps: tuple[float, ...]  # eps_ij = eps_i0 - eps_j0 (n,) rad, constant


@dataclass(frozen=True)
class LeaderTerm:
    """What a leader knows of the reference, per sample of the nominal trial."""

    weight: float  # l_i
    eps: tuple[float, ...]  # eps_i0 (n,) rad
    q0: list[Vec]  # q_0(t_s) (S, n) rad
    q0d: list[Vec]  # q_0'(t_s) (S, n) rad/s
    q0dd: list[Vec]  # q_0''(t_s) (S, n) rad/s^2


def neighbourhood_error(
    lam: Sequence[float], own: State, links: Sequence[Link], states: Sequence[State],
    leader: LeaderTerm | None, s: int,
) -> Vec:
    """delta_i (2,), eq. 15, from own state, the neighbours' states (in the order of
    ``links``) and, for a leader, the reference at sample s."""
    (q1, q2), (v1, v2), (x1, x2) = own
    l1, l2 = lam
    d1 = d2 = 0.0
    for link, ((p1, p2), (w1, w2), (y1, y2)) in zip(links, states):
        a, (e1, e2) = link.weight, link.eps
        d1 += a * ((x1 - y1) + (v1 - w1) + l1 * (q1 - p1 - e1))
        d2 += a * ((x2 - y2) + (v2 - w2) + l2 * (q2 - p2 - e2))
    if leader is not None:
        a, (e1, e2) = leader.weight, leader.eps
        (p1, p2), (w1, w2) = leader.q0[s], leader.q0d[s]
        d1 += a * (x1 + (v1 - w1) + l1 * (q1 - p1 - e1))
        d2 += a * (x2 + (v2 - w2) + l2 * (q2 - p2 - e2))
    return [d1, d2]


class TrialLearner:
    """The controller and learner of one agent for one trial (section 6, steps 2-9).

    Reads the previous iteration's profiles and writes this iteration's; samples
    that the trial does not reach keep the previous values (section 7).
    """

    def __init__(
        self, *, params: LawParams, gains: ImpedanceGains, P: Sequence[float],
        prev: Profiles, regressor: Regressor, leader: LeaderTerm | None,
    ) -> None:
        self.params, self.gains, self.P = params, gains, tuple(P)
        self.regressor, self.leader = regressor, leader
        self._prev = prev
        # Per-sample reads and writes go through flat array('d') buffers: indexing
        # numpy element by element costs more than the arithmetic, and lists of
        # lists would give the garbage collector thousands of objects to scan.
        self._alpha = _flat(prev.alpha)
        self._theta = _flat(prev.theta)
        self._sigma = _flat(prev.sigma)
        self._r = _flat(prev.r)
        if leader is not None:
            lam = gains.lam
            # r_i = q_0'' + eps'' + Lambda (q_0' + eps') with eps constant, Lambda' = 0.
            self._rho = [[a + lk * b for a, b, lk in zip(dd, d, lam)] for dd, d in zip(leader.q0dd, leader.q0d)]
        self.executed = 0
        self._consts = (gains.lam, self.P, gains.kf, gains.gam, leader)
        self._rates = (params.eta_alpha, params.eta_theta, params.eta_sigma, params.eta_r,
                       params.alpha_min, params.alpha_max, params.theta_bound, params.sigma_bound, params.r_bound)

    def control(self, s: int, own: State, links: Sequence[Link], states: Sequence[State], tau_e: Vec) -> tuple[Vec, Vec]:
        """Steps 2-9 at sample s: returns (tau, delta), both (2,), N m and rad/s.

        ``tau_e`` is the measured interaction torque tau_e(t_s). Written out for
        n = 2 joints and p = 3 parameters (the paper's arm): the general loops cost
        three times as much in Python, and so do min/max calls for clipping
        (``x if -b <= x <= b else ...`` gives the same values, NaN included).
        """
        lam, P, kf, gm, leader = self._consts
        (v1, v2), (x1, x2) = own[1], own[2]
        l1, l2 = lam
        d1, d2 = neighbourhood_error(lam, own, links, states, leader, s)
        (y11, y12, y13), (y21, y22, y23) = self.regressor(own[0], own[1])
        e_a, e_th, e_sg, e_r, a_lo, a_hi, b_th, b_sg, b_r = self._rates
        # 3. theta = sat(theta_prev - eta_theta Psi^T delta)
        th, i = self._theta, 3 * s
        t1 = th[i] - e_th * (y11 * d1 + y21 * d2)
        t2 = th[i + 1] - e_th * (y12 * d1 + y22 * d2)
        t3 = th[i + 2] - e_th * (y13 * d1 + y23 * d2)
        t1 = t1 if -b_th <= t1 <= b_th else (b_th if t1 > b_th else -b_th)
        t2 = t2 if -b_th <= t2 <= b_th else (b_th if t2 > b_th else -b_th)
        t3 = t3 if -b_th <= t3 <= b_th else (b_th if t3 > b_th else -b_th)
        th[i], th[i + 1], th[i + 2] = t1, t2, t3
        # 4. sigma = sat(sigma_prev - eta_sigma delta)
        sg, i = self._sigma, 2 * s
        s1 = sg[i] - e_sg * d1
        s2 = sg[i + 1] - e_sg * d2
        s1 = s1 if -b_sg <= s1 <= b_sg else (b_sg if s1 > b_sg else -b_sg)
        s2 = s2 if -b_sg <= s2 <= b_sg else (b_sg if s2 > b_sg else -b_sg)
        sg[i], sg[i + 1] = s1, s2
        # 5. rho = r_i(t) for a leader, else the learned r
        if leader is not None:
            r1, r2 = self._rho[s]
        else:
            r = self._r
            r1 = r[i] - e_r * d1
            r2 = r[i + 1] - e_r * d2
            r1 = r1 if -b_r <= r1 <= b_r else (b_r if r1 > b_r else -b_r)
            r2 = r2 if -b_r <= r2 <= b_r else (b_r if r2 > b_r else -b_r)
            r[i], r[i + 1] = r1, r2
        # 6. taubar = P delta + Lambda q' + tau_l' - Psi theta - sigma - rho,
        #    with tau_l' = K_F tau_e - Gamma tau_l
        e1, e2 = tau_e
        b1 = P[0] * d1 + l1 * v1 + (kf[0] * e1 - gm[0] * x1) - (y11 * t1 + y12 * t2 + y13 * t3) - s1 - r1
        b2 = P[1] * d2 + l2 * v2 + (kf[1] * e2 - gm[1] * x2) - (y21 * t1 + y22 * t2 + y23 * t3) - s2 - r2
        # 7. alpha = clip(alpha_prev + eta_alpha delta^T taubar)
        alpha = self._alpha[s] + e_a * (d1 * b1 + d2 * b2)
        alpha = alpha if a_lo <= alpha <= a_hi else (a_hi if alpha > a_hi else a_lo)
        # 8. store this iteration's profiles at s (theta, sigma, r above)
        self._alpha[s] = alpha
        self.executed = s + 1
        # 9. tau = tau_e - alpha taubar
        return [e1 - alpha * b1, e2 - alpha * b2], [d1, d2]

    def discard(self, s: int) -> None:
        """Forget sample s, the last one controlled: it counts as not executed."""
        prev = self._prev
        self._alpha[s] = prev.alpha[s]
        self._theta[3 * s: 3 * s + 3] = array("d", prev.theta[s].tobytes())
        self._sigma[2 * s: 2 * s + 2] = array("d", prev.sigma[s].tobytes())
        self._r[2 * s: 2 * s + 2] = array("d", prev.r[s].tobytes())
        self.executed = s

    def finish(self) -> Profiles:
        """This iteration's profiles: executed samples learned, the rest carried over."""
        # Samples from S_k on were never written: they hold the previous values.
        prev = self._prev
        out = Profiles(
            alpha=_unflat(self._alpha, prev.alpha.shape), theta=_unflat(self._theta, prev.theta.shape),
            sigma=_unflat(self._sigma, prev.sigma.shape), r=_unflat(self._r, prev.r.shape),
        )
        return out


def _flat(a: np.ndarray) -> array:
    return array("d", np.ascontiguousarray(a, dtype=np.float64).tobytes())


def _unflat(buf: array, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(buf, dtype=np.float64).reshape(shape).copy()


def filter_step(tl: Vec, te0: Vec, teh: Vec, te1: Vec, gains: ImpedanceGains, dt: float) -> Vec:
    """One RK4 step of tau_l' = K_F tau_e - Gamma tau_l (eq. 11), with tau_e at t, t + dt/2, t + dt.

    Separate from the plant's step: the filter does not depend on q, so this is the
    same arithmetic as a joint RK4 step of (q, q', tau_l). Written out for n = 2.
    """
    h, w = 0.5 * dt, dt / 6.0
    (f1, f2), (g1, g2) = gains.kf, gains.gam
    x, y = tl
    a1, b1, c1 = f1 * te0[0], f1 * teh[0], f1 * te1[0]
    a2, b2, c2 = f2 * te0[1], f2 * teh[1], f2 * te1[1]
    k1 = a1 - g1 * x
    k2 = b1 - g1 * (x + h * k1)
    k3 = b1 - g1 * (x + h * k2)
    k4 = c1 - g1 * (x + dt * k3)
    m1 = a2 - g2 * y
    m2 = b2 - g2 * (y + h * m1)
    m3 = b2 - g2 * (y + h * m2)
    m4 = c2 - g2 * (y + dt * m3)
    return [x + w * (k1 + 2.0 * k2 + 2.0 * k3 + k4), y + w * (m1 + 2.0 * m2 + 2.0 * m3 + m4)]
