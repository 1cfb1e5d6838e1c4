"""The compiled kernels give the same bits as the written-out plain-float law, plant
and filter they replaced (tests/plain_floats.py): no fastmath, the same operation
order, the same libm."""

import numpy as np
import pytest

from dilic.agents.core import kernels
from dilic.agents.core.impedance import split
from dilic.agents.core.law import Profiles
from dilic.agents.core.plant import TwoLink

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
    X = rng.normal(size=(1 + m, 4, 2))  # q, q', tau_l and the neighbours' gamma_hat
    wg = np.array([lk.weight if rng.random() < 0.6 else 0.0 for lk in links])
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
    prof, traj, out = prev.copy(), np.zeros((S, 5, 2)), np.zeros((4, 2))
    kernels.two_link_sample(
        s, X, 0, np.arange(1, 1 + m), np.array([lk.weight for lk in links]), wg,
        np.array([lk.eps for lk in links]).reshape(m, 2), np.array([1.0, *lead.eps]) if leader else np.zeros(3),
        np.ascontiguousarray(ref), tab, np.array([gains.lam, gains.gam, gains.kf, P, [1.0] * len(P)]),
        np.array([params.eta_alpha, params.eta_theta, params.eta_sigma, params.eta_r, params.alpha_min,
                  params.alpha_max, params.theta_bound, params.sigma_bound, params.r_bound, 1.0, 0.0, 0.0]),
        armv, dt, prof.alpha, prof.theta, prof.sigma, prof.r, traj, out, np.zeros((5, 3)))

    np.testing.assert_array_equal(bits(traj[s, 3:]), bits([tau, delta]))
    np.testing.assert_array_equal(bits(out[:3]), bits([qn, qdn, tln]))
    # gamma_hat, which the paper's law computes but does not use
    np.testing.assert_allclose(out[3], gamma_hat(X, links, wg, lead, s, gains.lam), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(bits(traj[s, :3]), bits(X[0, :3]))
    for name, arr in prof.arrays().items():
        np.testing.assert_array_equal(bits(arr), bits(want_prof.arrays()[name]), err_msg=name)


def gamma_hat(X, links, wg, lead, s, lam):
    """A leader's own gamma; a follower's a_ij-weighted mean, over the neighbours whose
    weight in ``wg`` is not 0, of gamma_hat_j + (gamma_i - gamma_j)."""
    lam = np.asarray(lam)
    q, qd, tl = X[0, 0], X[0, 1], X[0, 2]
    if lead is not None:
        return tl + (qd - np.asarray(lead.q0d[s])) + lam * (q - np.asarray(lead.q0[s]) - np.asarray(lead.eps))
    if not wg.any():
        return np.zeros(2)
    parts = [w * (X[1 + k, 3] + (tl - X[1 + k, 2]) + (qd - X[1 + k, 1]) + lam * (q - X[1 + k, 0] - np.asarray(lk.eps)))
             for k, (lk, w) in enumerate(zip(links, wg))]
    return sum(parts) / wg.sum()


@pytest.mark.parametrize("case", range(60))
def test_learning_from_gamma_hat_is_the_law_with_gamma_hat_in_place_of_c_delta(case):
    """rates[10] = 1: steps 3-5 and 7 take gamma_hat where the paper's law takes
    c_i delta; the feedback P c_i delta of step 6 is unchanged. Every other case has
    an input scale D: the torque is D times the law's, the regressor D^-1 Psi; in the
    cases from 40 on D is a full symmetric positive definite matrix (an inertia). The
    arms have n = 2, 3 or 7 joints and p = 3, 6 or 41 parameters (the paper's, the
    3-link and the Panda of examples/): the expected values below, in numpy, are the
    law's readable specification for any n and p."""
    rng = np.random.default_rng(1000 + case)
    n, p = [(2, 3), (3, 6), (7, 41)][case % 3]
    S, m = 20, int(rng.integers(1, 4))
    leader = bool(rng.integers(0, 2))
    X = rng.normal(size=(1 + m, 4, n))
    w = rng.uniform(0.5, 1.5, m)
    wg = np.where(rng.random(m) < 0.5, w, 0.0)
    wg[0] = w[0]  # a follower has a neighbour nearer a leader
    eps = 0.2 * rng.normal(size=(m, n))
    lam, gam, kf, P = rng.uniform(5, 15, n), rng.uniform(0.2, 0.6, n), np.ones(n), rng.uniform(5, 20, n)
    ref = rng.normal(size=(S, 3, n)) if leader else np.zeros((0, 3, n))
    lead = np.array([1.0, *(0.2 * rng.normal(size=n))]) if leader else np.zeros(1 + n)
    c = 1.0 / (w.sum() + lead[0])
    full = case >= 40
    rates = np.array([0.1, 0.1, 0.1, 10.0, 0.1, 20.0, 20.0, 20.0, 50.0, c, 1.0, 1.0 if full else 0.0])
    Psi, te = rng.normal(size=(n, p)), rng.normal(size=n)
    D = rng.uniform(0.01, 3.0, n) if case % 2 else np.ones(n)
    if full:
        A = rng.normal(size=(n, n))
        Dm = A @ A.T + 0.1 * np.eye(n)
        gains = np.vstack([np.array([lam, gam, kf, P, np.diag(Dm)]), Dm, np.linalg.inv(Dm)])
    else:
        Dm, gains = np.diag(D), np.array([lam, gam, kf, P, D])
    prev = Profiles(alpha=rng.uniform(0.5, 2, S), theta=rng.normal(size=(S, p)), sigma=rng.normal(size=(S, n)),
                    r=rng.normal(size=(S, n)))
    s = int(rng.integers(0, S))
    prof, tau, delta, dn, ghat = prev.copy(), np.zeros(n), np.zeros(n), np.zeros((3, n)), np.zeros(n)
    kernels.law_sample(s, X, 0, np.arange(1, 1 + m), w, wg, eps, lead, ref, Psi, te, gains, rates,
                       prof.alpha, prof.theta, prof.sigma, prof.r, tau, delta, dn, ghat)

    q, qd, tl = X[0, 0], X[0, 1], X[0, 2]
    z = [(tl - X[1 + k, 2]) + (qd - X[1 + k, 1]) + lam * (q - X[1 + k, 0] - eps[k]) for k in range(m)]
    d = sum(wk * zk for wk, zk in zip(w, z))
    if leader:
        own = tl + (qd - ref[s, 1]) + lam * (q - ref[s, 0] - lead[1:])
        d, g = d + own, own
    else:
        g = sum(wk * (X[1 + k, 3] + z[k]) for k, wk in enumerate(wg)) / wg.sum()
    Psi = np.linalg.solve(Dm, Psi)  # the regressor the law sees
    th = np.clip(prev.theta[s] - 0.1 * Psi.T @ g, -20, 20)
    sg = np.clip(prev.sigma[s] - 0.1 * g, -20, 20)
    rr = ref[s, 2] if leader else np.clip(prev.r[s] - 10.0 * g, -50, 50)
    taubar = P * (c * d) + lam * qd + (kf * te - gam * tl) - Psi @ th - sg - rr
    al = np.clip(prev.alpha[s] + 0.1 * g @ taubar, 0.1, 20.0)
    close = dict(rtol=1e-10, atol=1e-10) if full else dict(rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(delta, d, **close)
    np.testing.assert_allclose(ghat, g, **close)
    np.testing.assert_allclose(prof.theta[s], th, **close)
    np.testing.assert_allclose(prof.sigma[s], sg, **close)
    if not leader:
        np.testing.assert_allclose(prof.r[s], rr, **close)
    np.testing.assert_allclose(prof.alpha[s], al, **close)
    np.testing.assert_allclose(tau, te - al * Dm @ taubar, **close)
