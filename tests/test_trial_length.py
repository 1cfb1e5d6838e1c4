"""Trial-length draws (ALGORITHM.md section 7)."""

import numpy as np
import pytest
from scipy import stats

from dilic.agents.core import trial_length as tl


def draws(dist, n=400, seed=3):
    return np.array([tl.draw_length(dist, T=12.0, seed=seed, iteration=k) for k in range(1, n + 1)])


def test_mixture_is_full_half_the_time_else_uniform_above_t_min():
    x = draws(tl.Mixture())
    full = x == 12.0
    assert 0.4 < full.mean() < 0.6
    assert x[~full].min() >= 6.0 and x[~full].max() < 12.0


@pytest.mark.parametrize("dist, lo, hi", [
    (tl.Fixed(), 12.0, 12.0),
    (tl.Fixed(length=7.5), 7.5, 7.5),
    (tl.Uniform(low=3.0, high=9.0), 3.0, 9.0),
    (tl.TruncNormal(mean=8.0, std=2.0, low=6.0, high=11.0), 6.0, 11.0),
])
def test_every_distribution_stays_in_its_range(dist, lo, hi):
    x = draws(dist)
    assert x.min() >= lo and x.max() <= hi


# Kolmogorov-Smirnov against scipy.stats: a draw that stays in range but has the wrong shape
# (always `low`, clipped instead of rejected, a wrong std or mean) fails. The draws are
# seeded, so each p-value is one fixed number (these pass at p = 0.34-0.77); the mutations
# tried (uniform always low or skewed, truncnormal clipped or with 1.2 std, the mixture's
# uniform part narrowed or p_full ignored) fail it.
KS_N = 2000
KS_P = 1e-3


@pytest.mark.parametrize("dist, cdf", [
    (tl.Uniform(low=3.0, high=9.0), stats.uniform(loc=3.0, scale=6.0).cdf),
    (tl.TruncNormal(mean=8.0, std=2.0, low=6.0, high=11.0),
     stats.truncnorm(a=(6.0 - 8.0) / 2.0, b=(11.0 - 8.0) / 2.0, loc=8.0, scale=2.0).cdf),
    (tl.TruncNormal(mean=9.0, std=0.5, low=6.0, high=12.0),  # truncation far out: nearly normal
     stats.truncnorm(a=-6.0, b=6.0, loc=9.0, scale=0.5).cdf),
], ids=["uniform", "truncnormal", "truncnormal-wide"])
def test_draws_follow_their_distribution(dist, cdf):
    x = draws(dist, n=KS_N)
    assert len(np.unique(x)) == KS_N  # continuous: no atom (e.g. at low, or a clip at a bound)
    result = stats.kstest(x, cdf)
    assert result.pvalue > KS_P, result


def test_mixture_is_a_bernoulli_full_trial_or_a_uniform_above_t_min():
    dist = tl.Mixture(p_full=0.3, T_min=4.0)
    x = draws(dist, n=KS_N)
    full = x == 12.0
    assert stats.binomtest(int(full.sum()), KS_N, 0.3).pvalue > KS_P
    result = stats.kstest(x[~full], stats.uniform(loc=4.0, scale=8.0).cdf)
    assert result.pvalue > KS_P, result


def test_same_seed_same_draws_and_independent_of_order():
    d = tl.Mixture()
    assert np.array_equal(draws(d, seed=9), draws(d, seed=9))
    assert not np.array_equal(draws(d, seed=9), draws(d, seed=10))
    # iteration k's draw does not depend on the draws before it (resuming draws the same)
    assert tl.draw_length(d, T=12.0, seed=9, iteration=17) == draws(d, seed=9)[16]


def test_samples_are_floored_and_kept_in_range():
    assert tl.samples_of(9.3429, 0.001, 12000) == 9342
    assert tl.samples_of(0.3, 0.1, 120) == 3  # 0.3 / 0.1 = 2.9999999999999996
    assert tl.samples_of(50.0, 0.001, 12000) == 12000
    assert tl.samples_of(0.0, 0.001, 12000) == 1
