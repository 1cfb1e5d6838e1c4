"""The controller and learner of ALGORITHM.md sections 3-6."""

import numpy as np
import pytest

from dilic.agents.core import kernels, law
from dilic.agents.errors import ConfigError
from dilic.agents.core.graph import make_graph
from dilic.agents.core.impedance import split
from dilic.agents.core.law import Profiles
from dilic.agents.core.tables import gains_array

RATES = dict(eta_alpha=0.1, eta_theta=0.1, eta_sigma=0.1, eta_r=10.0)
BOUNDS = (0.1, 20.0, 20.0, 20.0, 50.0)


def law_step(s, X, w, eps, prof, *, lead=None, ref=None, gains=None, rates=RATES, te=(0.0, 0.0)):
    """The compiled law (steps 2-9) at sample s for agent row 0 of X (1 + m, 3, 2)
    with neighbours in rows 1..m (their gamma_hat 0); returns (tau, delta)."""
    gains = gains if gains is not None else gains_array(split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5]), [10.0, 10.0])
    Psi = np.zeros((2, 3))
    kernels.two_link_regressor(9.81, X[0, 0], X[0, 1], Psi)
    tau, delta, dn, ghat = np.zeros(2), np.zeros(2), np.zeros((3, 2)), np.zeros(2)
    r = np.array([rates["eta_alpha"], rates["eta_theta"], rates["eta_sigma"], rates["eta_r"], *BOUNDS, 1.0, 0.0, 0.0])
    X = np.concatenate([X, np.zeros((len(X), 1, 2))], axis=1)
    kernels.law_sample(s, X, 0, np.arange(1, len(X), dtype=np.int64), np.asarray(w, dtype=float),
                       np.asarray(w, dtype=float), np.asarray(eps, dtype=float).reshape(-1, 2),
                       np.zeros(3) if lead is None else np.asarray(lead, dtype=float),
                       np.zeros((0, 3, 2)) if ref is None else ref, Psi, np.asarray(te, dtype=float), gains, r,
                       prof.alpha, prof.theta, prof.sigma, prof.r, tau, delta, dn, ghat)
    return tau, delta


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
        gains = np.array([lam, [0.4, 0.4], [1.0, 1.0], [10.0, 10.0]])
        for i in g.ids:
            nbs = g.neighbours(i)
            X = np.array([st[i]] + [st[j] for j, _ in nbs])
            lead = [1.0, *eps[i]] if i in g.leaders else None
            ref = np.array([[q0, q0d, [0.0, 0.0]]]) if i in g.leaders else None
            _, delta = law_step(0, X, [w for _, w in nbs], [eps[i] - eps[j] for j, _ in nbs],
                                Profiles.initial(1, 2, 3), lead=lead, ref=ref, gains=gains)
            got += list(delta)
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


def run_samples(prof, S_k, rng, *, leader=False, rates=RATES):
    """The law over samples 0..S_k-1 with random states of the agent and one neighbour."""
    S = len(prof.alpha)
    ref = np.tile(np.array([[0.2, 0.3], [0.1, -0.1], [0.0, 0.0]]), (S, 1, 1)) if leader else None
    for s in range(S_k):
        X = rng.uniform(-1, 1, (2, 3, 2))
        law_step(s, X, [1.0], [[-0.1, -0.1]], prof, lead=[1.0, 0.1, 0.1] if leader else None, ref=ref,
                 rates=rates, te=rng.uniform(-3, 3, 2))


def random_profiles(rng, S):
    return Profiles(alpha=rng.uniform(0.5, 2, S), theta=rng.uniform(-1, 1, (S, 3)),
                    sigma=rng.uniform(-1, 1, (S, 2)), r=rng.uniform(-1, 1, (S, 2)))


@pytest.mark.parametrize("f_q", [0.0, 10.0])
def test_profiles_beyond_the_trial_are_carried_over_unchanged(f_q, rng):
    S, S_k, S_team = 400, 150, 120  # this agent computed 150 samples, the team's trial kept 120
    prev = random_profiles(rng, S)
    out = prev.copy()
    run_samples(out, S_k, rng)
    law.end_trial(out, prev, samples=S_team, written=S_k)
    law.q_filter(out, S_team, f_q, 0.001)
    for name, arr in out.arrays().items():
        np.testing.assert_array_equal(arr[S_team:], prev.arrays()[name][S_team:], err_msg=name)
        assert not np.array_equal(arr[:S_team], prev.arrays()[name][:S_team]), name


def test_q_filter_off_keeps_the_learned_values_exactly(rng):
    S = 200
    prev = random_profiles(rng, S)
    raw, filt = prev.copy(), prev.copy()
    seed = int(rng.integers(1 << 30))
    run_samples(raw, S, np.random.default_rng(seed))
    run_samples(filt, S, np.random.default_rng(seed))
    learned = raw.alpha.copy()
    law.q_filter(raw, S, 0.0, 0.001)
    law.q_filter(filt, S, 10.0, 0.001)
    # same raw learning; the filter changes it, f_q = 0 does not
    np.testing.assert_array_equal(raw.alpha, learned)
    assert not np.allclose(filt.alpha, learned)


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
    out = Profiles.initial(S, 2, 3)
    run_samples(out, S, rng, rates=dict(eta_alpha=1e6, eta_theta=1e6, eta_sigma=1e6, eta_r=1e6))
    assert out.alpha.min() >= 0.1 and out.alpha.max() <= 20.0
    assert set(np.unique(out.alpha)) <= {0.1, 20.0}
    for arr, b in ((out.theta, 20.0), (out.sigma, 20.0), (out.r, 50.0)):
        assert np.abs(arr).max() == b
        assert np.isin(np.abs(arr), [b]).mean() > 0.9


def test_a_leader_neither_updates_nor_uses_r(rng):
    S = 50
    prev = random_profiles(rng, S)
    out = prev.copy()
    run_samples(out, S, rng, leader=True)
    np.testing.assert_array_equal(out.r, prev.r)
    assert not np.array_equal(out.sigma, prev.sigma)


@pytest.mark.parametrize("case", range(40))
def test_the_compiled_filtfilt_gives_scipys_bits(case):
    from scipy.signal import butter, filtfilt, lfilter_zi

    rng = np.random.default_rng(case)
    f_q, dt = float(rng.choice([2.0, 5.0, 10.0, 20.0])), float(rng.choice([0.0005, 0.001, 0.002, 0.005]))
    b, a = butter(2, 2 * f_q * dt)
    S, m = int(rng.integers(31, 5000)), int(rng.integers(1, 9))
    X = rng.normal(size=(S, m)) * float(rng.choice([1e-6, 1.0, 1e4]))
    want = filtfilt(b, a, X, axis=0)
    kernels.filtfilt_columns(b, a, lfilter_zi(b, a), X)  # in place
    np.testing.assert_array_equal(X.view(np.int64), want.view(np.int64))


def test_hold_start_gives_sample_0_the_profiles_of_sample_1():
    prof = random_profiles(np.random.default_rng(3), 10)
    before = prof.copy()
    law.hold_start(prof, executed=5)
    for name, arr in prof.arrays().items():
        np.testing.assert_array_equal(arr[0], arr[1], err_msg=name)
        np.testing.assert_array_equal(arr[1:], before.arrays()[name][1:], err_msg=name)
    one = before.copy()
    law.hold_start(one, executed=1)  # a trial of one sample: nothing learned at sample 1 to take
    for name, arr in one.arrays().items():
        np.testing.assert_array_equal(arr, before.arrays()[name], err_msg=name)


def test_start_line_continues_thetas_line_through_the_two_samples_after_the_start_and_leaves_the_rest():
    prof = random_profiles(np.random.default_rng(5), 12)
    before = prof.copy()
    law.start_line(prof, executed=9, samples=3, bound=1e9)
    th, b = prof.theta, before.theta
    for s in range(3):  # on the line through samples 3 and 4, one step back per sample
        np.testing.assert_allclose(th[s], b[3] + (3 - s) * (b[3] - b[4]), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(th[3:], b[3:])
    for name in ("alpha", "sigma", "r"):  # theta alone
        np.testing.assert_array_equal(prof.arrays()[name], before.arrays()[name], err_msg=name)
    # clipped to theta's bound, as every learned theta is
    steep = before.copy()
    steep.theta[3], steep.theta[4] = 0.9, -0.9
    law.start_line(steep, executed=9, samples=3, bound=2.0)
    np.testing.assert_array_equal(steep.theta[:3], 2.0)
    # a trial too short to have the two samples after the start: nothing to draw the line from
    short = before.copy()
    law.start_line(short, executed=4, samples=3, bound=1e9)
    np.testing.assert_array_equal(short.theta, b)
    law.start_line(short, executed=9, samples=0, bound=1e9)  # off
    np.testing.assert_array_equal(short.theta, b)


def test_hold_hops_gives_a_followers_first_h_samples_the_profiles_of_sample_h():
    prof = random_profiles(np.random.default_rng(6), 12)
    before = prof.copy()
    law.hold_hops(prof, executed=9, samples=4)
    for name, arr in prof.arrays().items():  # all four profiles
        b = before.arrays()[name]
        for s in range(4):
            np.testing.assert_array_equal(arr[s], b[4], err_msg=name)
        np.testing.assert_array_equal(arr[4:], b[4:], err_msg=name)
    for executed, samples in ((4, 4), (3, 4), (9, 0)):  # sample h not run, or off: nothing moves
        same = before.copy()
        law.hold_hops(same, executed=executed, samples=samples)
        for name, arr in same.arrays().items():
            np.testing.assert_array_equal(arr, before.arrays()[name], err_msg=name)


def test_extend_gives_the_samples_no_trial_reached_the_profiles_of_the_last_one_that_ran():
    prof = random_profiles(np.random.default_rng(4), 10)
    before = prof.copy()
    law.extend(prof, executed=6)
    for name, arr in prof.arrays().items():
        np.testing.assert_array_equal(arr[:6], before.arrays()[name][:6], err_msg=name)
        for s in range(6, 10):
            np.testing.assert_array_equal(arr[s], arr[5], err_msg=name)
    full = before.copy()
    law.extend(full, executed=10)  # a full trial leaves nothing beyond it
    for name, arr in full.arrays().items():
        np.testing.assert_array_equal(arr, before.arrays()[name], err_msg=name)


def test_a_checkpoint_keeps_how_far_its_profiles_were_learned(tmp_path):
    from dilic.agents.results.storage import Checkpoint, load_checkpoint, save_checkpoint

    p = Profiles.initial(20, 2, 3)
    p.reach = 13
    before = Profiles.initial(20, 2, 3)
    before.reach = 9
    save_checkpoint(tmp_path / "cp.npz", Checkpoint(iteration=4, run="r", profiles=p, before=before))
    got = load_checkpoint(tmp_path / "cp.npz")
    assert (got.profiles.reach, got.before.reach) == (13, 9)
    assert p.copy().reach == 13


def test_an_agent_of_a_urdf_team_keeps_thetas_first_6_ms_on_the_line_after_each_trial():
    """The runner's end of a trial (both engines call it): filter, hold_start, then
    start_line, which a team with a URDF arm has by default (6 samples at 1 ms)."""
    from pathlib import Path

    from dilic.agents import config
    from dilic.agents.core import ends
    from dilic.agents.services.coordinator import agent_slice
    from dilic.agents.services.runner import learned_profiles

    three = Path(__file__).parent.parent / "examples" / "three_link.toml"
    rng = np.random.default_rng(6)
    for sl, exp in ((True, config.load(three)), (False, config.load(three, ["gains.start_line=0"]))):
        c = agent_slice(exp, 1)
        S, n, p = 400, exp.n, len(c.arm.columns)
        prev = Profiles.initial(S, n, p)
        prof = Profiles(alpha=rng.uniform(0.5, 2, S), theta=rng.uniform(-1, 1, (S, p)),
                        sigma=rng.uniform(-1, 1, (S, n)), r=rng.uniform(-1, 1, (S, n)))
        kept = learned_profiles(c, prof, prev, samples=300, written=300, status=ends.COMPLETED)
        th = kept.theta
        on_line = np.allclose(th[:6], th[6] + np.arange(6, 0, -1)[:, None] * (th[6] - th[7]), rtol=1e-9, atol=1e-12)
        assert on_line == sl
        np.testing.assert_array_equal(kept.sigma[0], kept.sigma[1])  # hold_start for the others, as before


def test_a_leader_learns_sigma_at_a_followers_rate_and_its_error_where_theta_cannot_learn_falls():
    """gains.leader_sigma_r = 1 (an option; default 0): a leader's sigma learns at
    eta_sigma + eta_r, the rate at which a follower learns its per-sample torque (sigma
    and r); the slice carries it as the leader's eta_sigma. A leader whose path crosses
    q1 + q2 = pi/2, where theta's column g cos(q1 + q2) vanishes and only sigma learns
    joint 2, keeps an error there without it: rms gamma at k = 50 0.37 % of k = 1 off,
    0.045 % on."""
    from dilic.agents import config
    from dilic.agents.services.coordinator import agent_slice
    from dilic.agents.services.simulate import simulate

    pair = ["iterations=50", "dt=0.002", "T=4.0", 'trial_length={kind="uniform", low=3.0, high=4.0}',
            "agents=[{id=1, offset=[0.3, 0.5]}, {id=2, offset=[0.2, 0.2]}]"]
    off = config.load(None, pair)
    g = off.gains
    assert g.leader_sigma_r == 0.0 and "leader_sigma_r = 0.0" in off.to_toml()
    assert agent_slice(off, 1).eta_sigma == agent_slice(off, 2).eta_sigma == g.eta_sigma
    exp = config.load(None, [*pair, "gains.leader_sigma_r=1"])
    assert (agent_slice(exp, 1).eta_sigma, agent_slice(exp, 2).eta_sigma) == (g.eta_sigma + g.eta_r, g.eta_sigma)
    half = config.load(None, [*pair, "gains.leader_sigma_r=0.5"])
    assert agent_slice(half, 1).eta_sigma == g.eta_sigma + 0.5 * g.eta_r
    with pytest.raises(ConfigError, match="leader_sigma_r"):
        config.load(None, [*pair, "gains.leader_sigma_r=-1"])
    exact = config.load(None, pair, exact=True)
    assert exact.gains.leader_sigma_r == 0.0 and agent_slice(exact, 1).eta_sigma == 0.1
    # q1 + q2 of the leader's path: 0.54 + 0.8 + 0.27 (sin + cos), across pi/2
    t = np.arange(0.0, 4.0, 0.01)
    q12 = 1.34 + 0.27 * (np.sin(0.5 * np.pi * t) + np.cos(0.5 * np.pi * t))
    assert q12.min() < np.pi / 2 < q12.max()

    def leader(e):
        rows = {(r["iteration"], r["agent"]): r for r in simulate(experiment=e)}
        assert all(r["status"] == "complete" for r in rows.values())
        return rows[50, 1]["gamma_rms"] / rows[1, 1]["gamma_rms"]

    on, without = leader(exp), leader(off)
    assert on < 1e-3 and without > 2e-3, (on, without)
