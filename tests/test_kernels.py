"""The compiled kernels give the same bits as the written-out plain-float law, plant
and filter they replaced (tests/plain_floats.py): no fastmath, the same operation
order, the same libm."""

import numpy as np
import pytest

from dilic.agents import kernels
from dilic.agents.impedance import split
from dilic.agents.law import Profiles
from dilic.agents.plant import TwoLink

from . import plain_floats as pf


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("case", range(200))
def test_one_sample_of_the_compiled_kernel_is_the_plain_float_law_bit_for_bit(case):
    rng = np.random.default_rng(case)
    S, dt = 40, float(rng.choice([0.001, 0.002]))
    arm = TwoLink(m=rng.uniform(0.5, 2), l=(l := rng.uniform(0.8, 1.2)), lc=l / 2, I=rng.uniform(0.3, 0.9))
    armv = np.array([arm.m * arm.lc * arm.lc + arm.I, arm.m * arm.l * arm.lc, arm.m * arm.l * arm.l,
                     (arm.m * arm.lc + arm.m * arm.l) * arm.g, arm.m * arm.lc * arm.g, arm.g])
    gains = split([1.0, 1.0], [15.4 + 0.1 / (case + 1)] * 2, [6.0 + 1.5 / (case + 1)] * 2)
    m = int(rng.integers(0, 4))
    leader = m == 0 or bool(rng.integers(0, 2))
    te, dist = rng.normal(size=(2 * S + 1, 2)), rng.normal(size=(2 * S + 1, 2))
    net = [(d[0] - e[0], d[1] - e[1]) for e, d in zip(te.tolist(), dist.tolist())]
    tab = np.ascontiguousarray(np.stack([te, np.array(net)], axis=1))
    P = tuple(rng.uniform(5, 30, 2))
    # small bounds in a third of the cases: the saturation is exercised too
    params = pf.LawParams(P=P, theta_bound=0.3 if case % 3 == 0 else 20.0, r_bound=0.5 if case % 3 == 1 else 50.0)
    prev = Profiles(alpha=rng.uniform(0.1, 3, S), theta=rng.normal(size=(S, 3)), sigma=rng.normal(size=(S, 2)),
                    r=10 * rng.normal(size=(S, 2)))
    links = [pf.Link(id=k + 2, weight=float(rng.uniform(0.5, 1.5)), eps=tuple(0.2 * rng.normal(size=2)))
             for k in range(m)]
    q0, q0d, q0dd = (rng.normal(size=(S, 2)).tolist() for _ in range(3))
    lead = pf.LeaderTerm(weight=1.0, eps=tuple(0.2 * rng.normal(size=2)), q0=q0, q0d=q0d, q0dd=q0dd) if leader else None
    s = int(rng.integers(0, S - 1))
    X = rng.normal(size=(1 + m, 3, 2))
    own = tuple(X[0, k].tolist() for k in range(3))
    states = [tuple(X[j, k].tolist() for k in range(3)) for j in range(1, 1 + m)]

    learner = pf.TrialLearner(params=params, gains=gains, P=P, prev=prev, leader=lead,
                              regressor=lambda q, qd: pf.regressor(arm.g, q, qd))
    tau, delta = learner.control(s, own, links, states, te[2 * s].tolist())
    qn, qdn = pf.Simulator(arm, dt, net).step(s, own[0], own[1], tau)
    tln = pf.filter_step(own[2], te[2 * s].tolist(), te[2 * s + 1].tolist(), te[2 * s + 2].tolist(), gains, dt)
    want_prof = learner.finish()

    ref = np.zeros((0, 3, 2))
    if leader:
        ref = np.stack([q0, q0d, [[a + lk * b for a, b, lk in zip(dd, d, gains.lam)] for dd, d in zip(q0dd, q0d)]],
                       axis=1)
    prof, traj, out = prev.copy(), np.zeros((S, 5, 2)), np.zeros((3, 2))
    kernels.two_link_sample(
        s, X, 0, np.arange(1, 1 + m), np.array([lk.weight for lk in links]),
        np.array([lk.eps for lk in links]).reshape(m, 2), np.array([1.0, *lead.eps]) if leader else np.zeros(3),
        np.ascontiguousarray(ref), tab, np.array([gains.lam, gains.gam, gains.kf, P]),
        np.array([params.eta_alpha, params.eta_theta, params.eta_sigma, params.eta_r, params.alpha_min,
                  params.alpha_max, params.theta_bound, params.sigma_bound, params.r_bound, 1.0]),
        armv, dt, prof.alpha, prof.theta, prof.sigma, prof.r, traj, out, np.zeros((3, 3)))

    np.testing.assert_array_equal(bits(traj[s, 3:]), bits([tau, delta]))
    np.testing.assert_array_equal(bits(out), bits([qn, qdn, tln]))
    np.testing.assert_array_equal(bits(traj[s, :3]), bits(X[0]))
    for name, arr in prof.arrays().items():
        np.testing.assert_array_equal(bits(arr), bits(want_prof.arrays()[name]), err_msg=name)
