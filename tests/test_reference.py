"""The law as dilic computes it against an independent implementation of ALGORITHM.md."""

import pytest

from dilic.agents.simulate import simulate

from .conftest import experiment
from .reference_impl import run

METRICS = ("gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2")


@pytest.mark.parametrize("f_q", [10.0, 0.0], ids=["q-filter", "exact-law"])
def test_simulation_matches_independent_implementation(f_q):
    exp = experiment("iterations=3", "dt=0.002", f"q_filter.f_q={f_q}")
    rows = simulate(experiment=exp)
    lengths = [r["samples"] for r in rows if r["agent"] == 1]
    assert len(set(lengths)) > 1, "the check should cover trials of different lengths"
    ref = run(N=2, edges=[(1, 2)], leaders={1}, eps=[[0.1, 0.1], [0.2, 0.2]],
              arms=[(1.0, 1.0, 0.5, 0.5, 9.81)] * 2, lengths=lengths, T=12.0, dt=0.002, f_q=f_q)
    for r in rows:
        want = ref[r["iteration"] - 1][r["agent"] - 1]
        for m in METRICS:
            assert r[m] == pytest.approx(want[m], rel=1e-6), (r["iteration"], r["agent"], m)
