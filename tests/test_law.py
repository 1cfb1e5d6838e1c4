"""The controller and learner of ALGORITHM.md sections 3-6."""

import numpy as np
import pytest

from dilic.agents import law
from dilic.agents.errors import ConfigError
from dilic.agents.graph import make_graph
from dilic.agents.impedance import split
from dilic.agents.law import LawParams, LeaderTerm, Link, Profiles, TrialLearner
from dilic.agents.plant import regressor


def random_graph(rng, N):
    edges = [(i, j, float(rng.uniform(0.2, 2.0))) for i in range(1, N + 1) for j in range(i + 1, N + 1)
             if rng.random() < 0.4]
    g0 = make_graph(range(1, N + 1), edges, range(1, N + 1))
    leaders = [int(rng.choice(c)) for c in g0.components()] + [i for i in range(1, N + 1) if rng.random() < 0.2]
    return make_graph(range(1, N + 1), edges, leaders)


@pytest.mark.parametrize("N", [1, 2, 3, 5, 8])
def test_delta_is_omega_kron_identity_times_gamma(N, rng):
    for _ in range(20):
        g = random_graph(rng, N)
        lam = tuple(rng.uniform(0.5, 20, 2))
        eps = {i: rng.uniform(-0.5, 0.5, 2) for i in g.ids}
        q0, q0d = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        st = {i: (list(rng.uniform(-2, 2, 2)), list(rng.uniform(-2, 2, 2)), list(rng.uniform(-2, 2, 2))) for i in g.ids}
        gamma = np.concatenate([(np.array(st[i][1]) - q0d) + np.array(lam) * (np.array(st[i][0]) - q0 - eps[i])
                                + np.array(st[i][2]) for i in g.ids])
        want = np.kron(g.omega(), np.eye(2)) @ gamma
        got = []
        for i in g.ids:
            links = [Link(id=j, weight=w, eps=tuple(eps[i] - eps[j])) for j, w in g.neighbours(i)]
            leader = (LeaderTerm(weight=1.0, eps=tuple(eps[i]), q0=[list(q0)], q0d=[list(q0d)], q0dd=[[0.0, 0.0]])
                      if i in g.leaders else None)
            got += law.neighbourhood_error(lam, st[i], links, [st[j] for j, _ in g.neighbours(i)], leader, 0)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [1, 2, 3, 10, 100])
def test_lambda_gamma_split_of_the_paper(k):
    g = split([1.0, 1.0], [15.4 + 0.1 / k] * 2, [6.0 + 1.5 / k] * 2)
    np.testing.assert_allclose(g.lam, [15.0, 15.0], rtol=1e-12)
    np.testing.assert_allclose(g.gam, [0.4 + 0.1 / k] * 2, rtol=1e-12)
    np.testing.assert_allclose(np.add(g.lam, g.gam), [15.4 + 0.1 / k] * 2, rtol=1e-14)
    np.testing.assert_allclose(np.multiply(g.lam, g.gam), [6.0 + 1.5 / k] * 2, rtol=1e-12)


def test_split_with_inertia_and_larger_root_first():
    g = split([2.0, 0.5], [10.0, 3.0], [8.0, 1.0])
    for lam, gam, m, c, kd in zip(g.lam, g.gam, [2.0, 0.5], [10.0, 3.0], [8.0, 1.0]):
        assert lam >= gam
        assert lam + gam == pytest.approx(c / m)
        assert lam * gam == pytest.approx(kd / m)
    assert g.kf == (0.5, 2.0)


def test_complex_roots_are_refused():
    with pytest.raises(ConfigError, match="C_d is too small for K_d"):
        split([1.0, 1.0], [1.0, 15.4], [6.0, 6.0])


def learner(prev, *, leader=False, **kw):
    params = LawParams(P=(10.0, 10.0), **kw)
    gains = split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5])
    lt = None
    if leader:
        S = len(prev.alpha)
        lt = LeaderTerm(weight=1.0, eps=(0.1, 0.1), q0=[[0.2, 0.3]] * S, q0d=[[0.1, -0.1]] * S, q0dd=[[0.0, 0.0]] * S)
    return TrialLearner(params=params, gains=gains, P=(10.0, 10.0), prev=prev,
                        regressor=lambda q, qd: regressor(9.81, q, qd), leader=lt)


def run_samples(tl, S_k, rng):
    links = [Link(id=2, weight=1.0, eps=(-0.1, -0.1))]
    for s in range(S_k):
        own = (list(rng.uniform(-1, 1, 2)), list(rng.uniform(-1, 1, 2)), list(rng.uniform(-1, 1, 2)))
        nb = [(list(rng.uniform(-1, 1, 2)), list(rng.uniform(-1, 1, 2)), list(rng.uniform(-1, 1, 2)))]
        tl.control(s, own, links, nb, list(rng.uniform(-3, 3, 2)))


def random_profiles(rng, S):
    return Profiles(alpha=rng.uniform(0.5, 2, S), theta=rng.uniform(-1, 1, (S, 3)),
                    sigma=rng.uniform(-1, 1, (S, 2)), r=rng.uniform(-1, 1, (S, 2)))


@pytest.mark.parametrize("f_q", [0.0, 10.0])
def test_profiles_beyond_the_trial_are_carried_over_unchanged(f_q, rng):
    S, S_k = 400, 150
    prev = random_profiles(rng, S)
    tl = learner(prev)
    run_samples(tl, S_k, rng)
    out = tl.finish(q_filter_hz=f_q, dt=0.001)
    for name, arr in out.arrays().items():
        np.testing.assert_array_equal(arr[S_k:], prev.arrays()[name][S_k:], err_msg=name)
        assert not np.array_equal(arr[:S_k], prev.arrays()[name][:S_k]), name


def test_q_filter_off_keeps_the_learned_values_exactly(rng):
    S = 200
    prev = random_profiles(rng, S)
    raw, filt = learner(prev.copy()), learner(prev.copy())
    seed = int(rng.integers(1 << 30))
    run_samples(raw, S, np.random.default_rng(seed))
    run_samples(filt, S, np.random.default_rng(seed))
    a, b = raw.finish(q_filter_hz=0.0, dt=0.001), filt.finish(q_filter_hz=10.0, dt=0.001)
    # same raw learning; the filter changes it, f_q = 0 does not
    raw_alpha = np.frombuffer(raw._alpha)
    np.testing.assert_array_equal(a.alpha, raw_alpha)
    assert not np.allclose(b.alpha, raw_alpha)


def test_q_filter_is_the_zero_phase_butterworth(rng):
    from scipy.signal import butter, filtfilt
    S = 500
    p = random_profiles(rng, S)
    want = {k: v.copy() for k, v in p.arrays().items()}
    law.q_filter(p, 300, 10.0, 0.001)
    b, a = butter(2, 2 * 10.0 * 0.001)
    for k, v in want.items():
        v[:300] = filtfilt(b, a, v[:300], axis=0)
        np.testing.assert_array_equal(p.arrays()[k], v)
    short = random_profiles(rng, 30)
    before = short.copy()
    law.q_filter(short, 30, 10.0, 0.001)  # S_k <= 30: skipped
    np.testing.assert_array_equal(short.alpha, before.alpha)


def test_large_rates_drive_every_profile_into_its_bounds(rng):
    S = 100
    tl = learner(Profiles.initial(S, 2, 3), eta_alpha=1e6, eta_theta=1e6, eta_sigma=1e6, eta_r=1e6)
    run_samples(tl, S, rng)
    out = tl.finish(q_filter_hz=0.0, dt=0.001)
    assert out.alpha.min() >= 0.1 and out.alpha.max() <= 20.0
    assert set(np.unique(out.alpha)) <= {0.1, 20.0}
    for arr, b in ((out.theta, 20.0), (out.sigma, 20.0), (out.r, 50.0)):
        assert np.abs(arr).max() == b
        assert np.isin(np.abs(arr), [b]).mean() > 0.9


def test_a_leader_neither_updates_nor_uses_r(rng):
    S = 50
    prev = random_profiles(rng, S)
    tl = learner(prev, leader=True)
    run_samples(tl, S, rng)
    out = tl.finish(q_filter_hz=0.0, dt=0.001)
    np.testing.assert_array_equal(out.r, prev.r)
