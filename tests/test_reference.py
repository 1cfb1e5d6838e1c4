"""The law as dilic computes it against an independent implementation of ALGORITHM.md."""

import pytest

from dilic.agents import config
from dilic.agents.simulate import simulate

from .reference_impl import run

METRICS = ("gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2")


@pytest.mark.parametrize("exact", [False, True], ids=["default", "exact-law"])
def test_simulation_matches_independent_implementation(exact):
    exp = config.load(None, ["iterations=3", "dt=0.002"], exact=exact)
    rows = simulate(experiment=exp)
    f_q = 0.0 if exact else 10.0

    def P(k):  # the default ramps P from 10 (k = 1) to 30 (k = 21)
        return 10.0 if exact else 10.0 + 20.0 * min(1.0, (k - 1) / 20)

    lengths = [r["samples"] for r in rows if r["agent"] == 1]
    assert len(set(lengths)) > 1, "the check should cover trials of different lengths"
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]],
              arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * 2, lengths=lengths, T=12.0, dt=0.002, P=P, f_q=f_q)
    for r in rows:
        want = ref[r["iteration"] - 1][r["agent"] - 1]
        for m in METRICS:
            assert r[m] == pytest.approx(want[m], rel=1e-6), (r["iteration"], r["agent"], m)
