"""The law as dilic computes it against an independent implementation of ALGORITHM.md."""

import pytest

from dilic.agents import config
from dilic.agents.services.simulate import simulate

from .reference_impl import run

METRICS = ("gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2")


def rates(gains, dt):
    r = gains.rates_at(dt)
    return dict(eta_a=r["eta_alpha"], eta_th=r["eta_theta"], eta_s=r["eta_sigma"], eta_r=r["eta_r"])


def drawn_lengths(exp):
    from dilic.agents.core.trial_length import draw_length, samples_of

    return [samples_of(draw_length(exp.trial_length, T=exp.T, seed=exp.seed, iteration=k), exp.dt, exp.samples)
            for k in range(1, exp.iterations + 1)]


@pytest.mark.parametrize("exact", [False, True], ids=["default", "exact-law"])
def test_simulation_matches_independent_implementation(exact):
    exp = config.load(None, ["iterations=3", "dt=0.002"], exact=exact)
    rows = simulate(experiment=exp)
    g = exp.gains
    lengths = drawn_lengths(exp)
    assert len(set(lengths)) > 1, "the check should cover trials of different lengths"
    arms = [(1.0, 1.0, 0.5, 0.5, 9.81)] * 2
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]], arms=arms, lengths=lengths,
              T=12.0, dt=0.002, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q, normalise=g.normalise,
              loop_gain=g.loop_gain, estimate=g.estimate, hold_start=g.hold_start, extend=g.extend,
              **rates(g, exp.dt))
    for r in rows:
        want, S_k = ref[r["iteration"] - 1]
        assert r["samples"] == S_k
        for m in METRICS:
            assert r[m] == pytest.approx(want[r["agent"] - 1][m], rel=1e-6), (r["iteration"], r["agent"], m)


def test_trials_that_end_on_a_safety_stop_match_the_independent_implementation():
    # agent 2's second joint may not pass 0.78 rad; the paper's reference takes it to about 0.82 rad,
    # so every trial ends when it gets there, for the whole team
    exp = config.load(None, ["iterations=3", "dt=0.002", "agents.2.arm.q_max=[3.0, 0.78]"])
    rows = simulate(experiment=exp)
    g = exp.gains
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]], arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * 2,
              lengths=drawn_lengths(exp), T=12.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0],
              f_q=exp.q_filter.f_q, normalise=g.normalise, loop_gain=g.loop_gain, q_max=[[3.0, 3.0], [3.0, 0.78]],
              revert=g.revert, backoff=g.backoff, estimate=g.estimate, hold_start=g.hold_start, extend=g.extend,
              **rates(g, exp.dt))
    assert all(S_k < exp.samples for _, S_k in ref)  # every trial was cut short
    assert all(r["status"].startswith("safety stop: agent 2, q2 = 0.78") for r in rows)
    for r in rows:
        want, S_k = ref[r["iteration"] - 1]
        assert r["samples"] == S_k, r
        for m in METRICS:
            assert r[m] == pytest.approx(want[r["agent"] - 1][m], rel=1e-6), (r["iteration"], r["agent"], m)


def test_a_team_whose_followers_are_one_to_three_hops_from_the_leader_matches_the_independent_implementation():
    # a ring of four with a tail, the leader on the ring: followers estimate gamma from
    # neighbours one hop nearer (agent 4 from 1 and 3 both, agent 5 from 4), weighted
    edges = [(1, 2, 0.7), (2, 3, 1.3), (3, 4, 1.0), (4, 1, 0.9), (4, 5, 1.2)]
    offsets = [[0.1, 0.1], [0.2, 0.2], [0.0, 0.3], [0.3, 0.0], [0.1, 0.2]]
    arms = [(1.0, 1.0, 0.5, 0.5), (1.4, 1.0, 0.5, 0.4), (0.7, 0.9, 0.45, 0.5), (1.0, 1.1, 0.55, 0.6), (1.2, 0.9, 0.45, 0.7)]
    agents = ", ".join(f"{{id={i + 1}, offset={o}, arm={{m={a[0]}, l={a[1]}, lc={a[2]}, I={a[3]}}}}}"
                       for i, (o, a) in enumerate(zip(offsets, arms)))
    exp = config.load(None, ["iterations=3", "dt=0.002", "T=3.0", 'trial_length={kind="uniform", low=2.0, high=3.0}',
                             f"agents=[{agents}]", f"edges={[list(e) for e in edges]}", "leaders=[2]"])
    rows = simulate(experiment=exp)
    g = exp.gains
    assert g.estimate and g.hold_start and g.extend and g.normalise  # the default law
    ref = run(N=5, edges=edges, leaders={2}, eps=offsets, arms=[(*a, 9.81) for a in arms], lengths=drawn_lengths(exp),
              T=3.0, dt=exp.dt, P=lambda k: g.P_at(k, 2, exp.dt)[0], f_q=exp.q_filter.f_q, normalise=g.normalise,
              loop_gain=g.loop_gain, estimate=True, hold_start=True, extend=True, **rates(g, exp.dt))
    for r in rows:
        want, S_k = ref[r["iteration"] - 1]
        assert r["samples"] == S_k
        for m in METRICS:
            assert r[m] == pytest.approx(want[r["agent"] - 1][m], rel=1e-6), (r["iteration"], r["agent"], m)
