"""Trial-length draws (ALGORITHM.md section 7)."""

import numpy as np
import pytest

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
