"""The law as dilic computes it against an independent implementation of ALGORITHM.md."""

import numpy as np
import pytest

from dilic.agents import config
from dilic.agents.results.folder import read
from dilic.agents.services.simulate import simulate

from .reference_impl import run

METRICS = ("gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2")
# What is compared, per trial and agent: the five metrics, each to REL of its value; the
# executed samples' q, gamma and tau, and the profiles learned (alpha, theta, sigma, r
# over the whole T), each series to REL of its largest magnitude. The two implementations
# round differently (a numpy solve and array sums against dilic's compiled loop); measured
# here: at most 1.5e-14 on the metrics, 5e-14 on the series (gamma, a difference of
# nearly equal terms). A change of 1e-9 in one learning rate gives 1e-11 and more.
REL = 1e-13
SAMPLED = ("q", "gamma", "tau")
PROFILES = ("alpha", "theta", "sigma", "r")


def gaps(rows, out, ref) -> dict[str, float]:
    """The largest relative gap of each compared quantity; asserts the lengths agree."""
    worst: dict[str, float] = {}
    run = read(out)
    for r in rows:
        want, S_k, series = ref[r["iteration"] - 1]
        assert r["samples"] == S_k, r
        i = r["agent"]
        for m in METRICS:
            g = abs(r[m] - want[i - 1][m]) / abs(want[i - 1][m])
            worst[m] = max(worst.get(m, 0.0), g)
        z = run.trial(r["iteration"])
        for name in SAMPLED + PROFILES:
            got, exp = z[f"agent{i}/{name}"], series[i - 1][name]
            assert got.shape == exp.shape, (r["iteration"], i, name, got.shape, exp.shape)
            scale = float(np.max(np.abs(exp)))  # 0 for a series that is all zeros (a leader's r)
            diff = float(np.max(np.abs(got - exp)))
            g = diff / scale if scale > 0 else (0.0 if diff == 0 else np.inf)
            worst[name] = max(worst.get(name, 0.0), g)
    return worst


def check(rows, out, ref, rel: float = REL) -> None:
    worst = gaps(rows, out, ref)
    assert set(worst) == set(METRICS + SAMPLED + PROFILES)
    bad = {k: v for k, v in worst.items() if not v <= rel}
    assert not bad, f"relative gaps above {rel}: {bad} (all: {worst})"


def rates(gains, dt):
    r = gains.rates_at(dt)
    return dict(eta_a=r["eta_alpha"], eta_th=r["eta_theta"], eta_s=r["eta_sigma"], eta_r=r["eta_r"],
                leader_sigma_r=gains.leader_sigma_r)


def drawn_lengths(exp):
    from dilic.agents.core.trial_length import draw_length, samples_of

    return [samples_of(draw_length(exp.trial_length, T=exp.T, seed=exp.seed, iteration=k), exp.dt, exp.samples)
            for k in range(1, exp.iterations + 1)]


@pytest.mark.parametrize("exact", [False, True], ids=["default", "exact-law"])
def test_simulation_matches_independent_implementation(exact, tmp_path):
    exp = config.load(None, ["iterations=3", "dt=0.002"], exact=exact)
    rows = simulate(experiment=exp, out=tmp_path, trial_dtype="float64")  # the series as computed
    g = exp.gains
    lengths = drawn_lengths(exp)
    assert len(set(lengths)) > 1, "the check should cover trials of different lengths"
    arms = [(1.0, 1.0, 0.5, 0.5, 9.81)] * 2
    pair = dict(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]], arms=arms, lengths=lengths,
                T=12.0, dt=0.002, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q, normalise=g.normalise,
                loop_gain=g.loop_gain, loop_arm=g.loop_arm, estimate=g.estimate, hold_start=g.hold_start,
                extend=g.extend)
    check(rows, tmp_path, run(**pair, **rates(g, exp.dt)))
    if exact:
        return
    # gains.leader_sigma_r: the leader's sigma at eta_sigma + 0.5 eta_r (the slice's eta_sigma)
    assert g.leader_sigma_r == 0.0
    half = config.load(None, ["iterations=3", "dt=0.002", "gains.leader_sigma_r=0.5"])
    rows = simulate(experiment=half, out=tmp_path / "half", trial_dtype="float64")
    check(rows, tmp_path / "half", run(**pair, **rates(half.gains, half.dt)))
    assert gaps(rows, tmp_path / "half", run(**pair, **rates(g, exp.dt)))["sigma"] > 1e-3


def test_trials_that_end_on_a_safety_stop_match_the_independent_implementation(tmp_path):
    # agent 2's second joint may not pass 0.78 rad; the paper's reference takes it to about 0.82 rad,
    # so every trial ends when it gets there, for the whole team
    exp = config.load(None, ["iterations=3", "dt=0.002", "agents.2.arm.q_max=[3.0, 0.78]"])
    rows = simulate(experiment=exp, out=tmp_path, trial_dtype="float64")  # the series as computed
    g = exp.gains
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]], arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * 2,
              lengths=drawn_lengths(exp), T=12.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0],
              f_q=exp.q_filter.f_q, normalise=g.normalise, loop_gain=g.loop_gain, loop_arm=g.loop_arm, q_max=[[3.0, 3.0], [3.0, 0.78]],
              revert=g.revert, backoff=g.backoff, estimate=g.estimate, hold_start=g.hold_start, extend=g.extend,
              **rates(g, exp.dt))
    assert all(S_k < exp.samples for _, S_k, _ in ref)  # every trial was cut short
    assert all(r["status"].startswith("safety stop: agent 2, q2 = 0.78") for r in rows)
    check(rows, tmp_path, ref)


def test_a_team_whose_followers_are_one_to_three_hops_from_the_leader_matches_the_independent_implementation(tmp_path):
    # a ring of four with a tail, the leader on the ring: followers estimate gamma from
    # neighbours one hop nearer (agent 4 from 1 and 3 both, agent 5 from 4), weighted
    edges = [(1, 2, 0.7), (2, 3, 1.3), (3, 4, 1.0), (4, 1, 0.9), (4, 5, 1.2)]
    offsets = [[0.1, 0.1], [0.2, 0.2], [0.0, 0.3], [0.3, 0.0], [0.1, 0.2]]
    arms = [(1.0, 1.0, 0.5, 0.5), (1.4, 1.0, 0.5, 0.4), (0.7, 0.9, 0.45, 0.5), (1.0, 1.1, 0.55, 0.6), (1.2, 0.9, 0.45, 0.7)]
    agents = ", ".join(f"{{id={i + 1}, offset={o}, arm={{m={a[0]}, l={a[1]}, lc={a[2]}, I={a[3]}}}}}"
                       for i, (o, a) in enumerate(zip(offsets, arms)))
    exp = config.load(None, ["iterations=3", "dt=0.002", "T=3.0", 'trial_length={kind="uniform", low=2.0, high=3.0}',
                             f"agents=[{agents}]", f"edges={[list(e) for e in edges]}", "leaders=[2]"])
    rows = simulate(experiment=exp, out=tmp_path, trial_dtype="float64")  # the series as computed
    g = exp.gains
    assert g.estimate and g.hold_start and g.extend and g.normalise  # the default law
    ref = run(N=5, edges=edges, leaders={2}, eps=offsets, arms=[(*a, 9.81) for a in arms], lengths=drawn_lengths(exp),
              T=3.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q, normalise=g.normalise,
              loop_gain=g.loop_gain, loop_arm=g.loop_arm, estimate=True, hold_start=True, extend=True, **rates(g, exp.dt))
    check(rows, tmp_path, ref)


def test_a_line_whose_far_followers_hold_their_first_samples_matches_the_independent_implementation(tmp_path):
    """gains.hold_hops, lowered to 2 so that a line of nine (8 hops) holds six of its
    followers: after each trial a follower h > 2 hops out gives its profiles of samples
    0 .. h - 1 those of sample h. (The depth cap is off here: the reference has the
    loop_gain bound only.)"""
    N = 9
    edges = [(i, i + 1, 1.0 + 0.1 * (i % 3)) for i in range(1, N)]
    offsets = [[0.05 * (i % 4), 0.1 - 0.03 * (i % 3)] for i in range(N)]
    agents = ", ".join(f"{{id={i + 1}, offset={o}}}" for i, o in enumerate(offsets))
    exp = config.load(None, ["iterations=3", "dt=0.002", "T=3.0", 'trial_length={kind="uniform", low=2.0, high=3.0}',
                             f"agents=[{agents}]", f"edges={[list(e) for e in edges]}", "leaders=[1]",
                             "gains.hold_hops=2", "gains.depth_ref=0"])
    rows = simulate(experiment=exp, out=tmp_path, trial_dtype="float64")
    g = exp.gains
    assert max(exp.graph.hops().values()) == 8 and g.hold_hops == 2
    ref = run(N=N, edges=edges, leaders={1}, eps=offsets, arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * N,
              lengths=drawn_lengths(exp), T=3.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q,
              normalise=g.normalise, loop_gain=g.loop_gain, loop_arm=g.loop_arm, estimate=True, hold_start=True,
              extend=True, hold_hops=2, **rates(g, exp.dt))
    series = ref[-1][2]
    assert np.all(series[8]["theta"][:8] == series[8]["theta"][8]) and not np.all(
        series[2]["theta"][:2] == series[2]["theta"][2])  # held 8 hops out, not 2
    # the rounding adds along the line's estimates: measured 2.2e-13 on this line with
    # and without the hold (1e-13 on the shallow teams above)
    check(rows, tmp_path, ref, rel=5e-13)
    unheld = run(N=N, edges=edges, leaders={1}, eps=offsets, arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * N,
                 lengths=drawn_lengths(exp), T=3.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0],
                 f_q=exp.q_filter.f_q, normalise=g.normalise, loop_gain=g.loop_gain, loop_arm=g.loop_arm,
                 estimate=True, hold_start=True, extend=True, **rates(g, exp.dt))
    assert gaps(rows, tmp_path, unheld)["theta"] > 1e-6  # the hold is what the two share


def test_a_light_arm_whose_fastest_loop_loop_arm_bounds_matches_the_independent_implementation(tmp_path):
    """gains.loop_arm: a follower of I = 0.16 kg m^2 (its M^-1 reaches 11) and a heavy
    link that gravity loads. Its loop_gain is loop_arm K / X (0.046, not 0.11); the
    reference computes X on its own (numpy's eigvals of M^-1 S, its own M and Psi).
    The follower's alpha_max, 0.0455 / (25 dt) = 0.91 at 2 ms, is below alpha's start
    of 1, so the clip acts from sample 0 on: a wrong X shows in alpha. Without the
    bound trial 1 ends on a safety stop."""
    light = '{id=2, offset=[0.2, 0.2], arm={m=2.58, l=1.0, lc=0.356, I=0.16}}'
    over = ["iterations=3", "dt=0.002", "T=3.0", 'trial_length={kind="uniform", low=2.0, high=3.0}',
            f"agents=[{{id=1, offset=[0.1, 0.1]}}, {light}]"]
    exp = config.load(None, over)
    g = exp.gains
    assert g.loop_arm == 2.0
    rows = simulate(experiment=exp, out=tmp_path / "run", trial_dtype="float64")
    assert [r["status"] for r in rows] == ["complete"] * 6
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]],
              arms=[(1.0, 1.0, 0.5, 0.5, 9.81), (2.58, 1.0, 0.356, 0.16, 9.81)], lengths=drawn_lengths(exp), T=3.0,
              dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q, normalise=g.normalise,
              loop_gain=g.loop_gain, loop_arm=g.loop_arm, estimate=True, hold_start=True, extend=True,
              **rates(g, exp.dt))
    check(rows, tmp_path / "run", ref)
    off = simulate(experiment=config.load(None, [*over, "iterations=1", "gains.loop_arm=0"]))
    assert off[1]["status"].startswith("safety stop: agent 2"), off[1]["status"]
