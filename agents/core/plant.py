"""The paper's planar 2-link manipulator (ALGORITHM.md section 2), in plain floats.

    M(q) q'' + C(q, q') q' + G(q) = tau - tau_e(t) + d(t)

A 2x2 problem is faster in Python floats than in numpy (no array allocation per
operation); ``benchmarks/step.py`` measures the difference. Vectors are lists or
tuples of floats, joint angles in rad, torques in N m.
"""

from __future__ import annotations

import math
from math import cos, sin
from dataclasses import dataclass

N_JOINTS = 2  # n
N_PARAMS = 3  # p, the length of theta


@dataclass(frozen=True)
class TwoLink:
    """Arm parameters, identical for both links (the paper's model)."""

    m: float = 1.0  # link mass [kg]
    l: float = 1.0  # link length [m]
    lc: float = 0.5  # distance to the link's centre of mass [m]
    I: float = 0.5  # link inertia about its centre of mass [kg m^2]
    g: float = 9.81  # gravity [m/s^2]

    @property
    def a(self) -> float:
        return self.m * self.lc**2 + self.I

    @property
    def b(self) -> float:
        return self.m * self.l * self.lc

    @property
    def theta(self) -> list[float]:
        """True parameters (p,) with ``C q' + G = Psi(q, q') theta``; unknown to the controller."""
        return [self.b, self.m * self.lc + self.m * self.l, self.m * self.lc]


def mass_matrix(arm: TwoLink, q: list[float]) -> list[list[float]]:
    """M(q), (2, 2) kg m^2, symmetric positive definite."""
    a, b, c2 = arm.a, arm.b, math.cos(q[1])
    m12 = a + b * c2
    return [[a + arm.m * arm.l**2 + 2.0 * b * c2, m12], [m12, a]]


def coriolis(arm: TwoLink, q: list[float], qd: list[float]) -> list[list[float]]:
    """C(q, q'), (2, 2) kg m^2/s, with dM/dt - 2C skew-symmetric."""
    h = arm.b * math.sin(q[1])
    return [[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], 0.0]]


def gravity(arm: TwoLink, q: list[float]) -> list[float]:
    """G(q), (2,) N m."""
    m, lc, l, g = arm.m, arm.lc, arm.l, arm.g
    c12 = math.cos(q[0] + q[1])
    return [(m * lc + m * l) * g * math.cos(q[0]) + m * lc * g * c12, m * lc * g * c12]


def regressor(g: float, q: list[float], qd: list[float]) -> list[list[float]]:
    """Psi(q, q'), (2, 3), with ``C q' + G = Psi theta`` (paper property P2). Known to the controller."""
    s2 = math.sin(q[1])
    gc12 = g * math.cos(q[0] + q[1])
    return [
        [-s2 * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), g * math.cos(q[0]), gc12],
        [s2 * qd[0] * qd[0], 0.0, gc12],
    ]


class Simulator:
    """Integrates one arm: RK4 over [t, t + dt] with tau held (section 6, step 10).

    ``net`` is the known external torque per half-sample, ``-tau_e(t) + d(t)`` at
    t = h dt / 2 for h = 0..2S (the plant's view; the controller never reads d).
    """

    def __init__(self, arm: TwoLink, dt: float, net: list[tuple[float, float]]) -> None:
        m, lc, l, g = arm.m, arm.lc, arm.l, arm.g
        self._a = m * lc * lc + arm.I
        self._b = m * l * lc
        self._ml2 = m * l * l
        self._g1 = (m * lc + m * l) * g
        self._g2 = m * lc * g
        self.dt = dt
        self.net = net

    def accel(self, q1: float, q2: float, v1: float, v2: float, u1: float, u2: float) -> tuple[float, float]:
        """q'' = M^-1 (u - C q' - G) for net torque u (rad/s^2), the 2x2 solve written out."""
        a, b = self._a, self._b
        c2 = cos(q2)
        h = b * sin(q2)
        gc12 = self._g2 * cos(q1 + q2)
        m11 = a + self._ml2 + 2.0 * b * c2
        m12 = a + b * c2
        r1 = u1 - (-h * v2 * v1 - h * (v1 + v2) * v2 + self._g1 * cos(q1) + gc12)
        r2 = u2 - (h * v1 * v1 + gc12)
        det = m11 * a - m12 * m12
        return (a * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def step(self, s: int, q: list[float], qd: list[float], tau: list[float]) -> tuple[list[float], list[float]]:
        """(q, q') at t_{s+1} from (q, q') at t_s under torque tau held over the step."""
        dt, h = self.dt, 0.5 * self.dt
        n0, nh, n1 = self.net[2 * s], self.net[2 * s + 1], self.net[2 * s + 2]
        t1, t2 = tau
        q1, q2 = q
        v1, v2 = qd
        acc = self.accel
        a1, a2 = acc(q1, q2, v1, v2, t1 + n0[0], t2 + n0[1])
        b1, b2 = acc(q1 + h * v1, q2 + h * v2, v1 + h * a1, v2 + h * a2, t1 + nh[0], t2 + nh[1])
        c1, c2 = acc(q1 + h * (v1 + h * a1), q2 + h * (v2 + h * a2), v1 + h * b1, v2 + h * b2, t1 + nh[0], t2 + nh[1])
        d1, d2 = acc(q1 + dt * (v1 + h * b1), q2 + dt * (v2 + h * b2), v1 + dt * c1, v2 + dt * c2, t1 + n1[0], t2 + n1[1])
        # position stages: k1 = v, k2 = v + h a, k3 = v + h b, k4 = v + dt c
        k = dt / 6.0
        return (
            [q1 + k * (v1 + 2.0 * (v1 + h * a1) + 2.0 * (v1 + h * b1) + (v1 + dt * c1)),
             q2 + k * (v2 + 2.0 * (v2 + h * a2) + 2.0 * (v2 + h * b2) + (v2 + dt * c2))],
            [v1 + k * (a1 + 2.0 * b1 + 2.0 * c1 + d1), v2 + k * (a2 + 2.0 * b2 + 2.0 * c2 + d2)],
        )
