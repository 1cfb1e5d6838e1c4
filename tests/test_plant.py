"""The 2-link dynamics of ALGORITHM.md section 2."""

import numpy as np
import pytest

from dilic.agents.core import plant
from dilic.agents.core.plant import TwoLink

ARMS = [TwoLink(), TwoLink(m=2.3, l=0.7, lc=0.31, I=0.12, g=9.81)]


def random_states(rng, count=50):
    return [(rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)) for _ in range(count)]


@pytest.mark.parametrize("arm", ARMS)
def test_mass_matrix_symmetric_positive_definite(arm, rng):
    for q, _ in random_states(rng):
        M = np.array(plant.mass_matrix(arm, list(q)))
        np.testing.assert_allclose(M, M.T, rtol=0, atol=0)
        assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("arm", ARMS)
def test_mdot_minus_2c_is_skew(arm, rng):
    for q, qd in random_states(rng):
        h = 1e-6  # dM/dt = dM/dq2 q2' (M depends on q2 only), by central difference
        dM = (np.array(plant.mass_matrix(arm, [q[0], q[1] + h])) - np.array(plant.mass_matrix(arm, [q[0], q[1] - h]))) / (2 * h)
        N = dM * qd[1] - 2 * np.array(plant.coriolis(arm, list(q), list(qd)))
        np.testing.assert_allclose(N + N.T, 0, atol=1e-7)


@pytest.mark.parametrize("arm", ARMS)
def test_regressor_times_theta_is_coriolis_plus_gravity(arm, rng):
    for q, qd in random_states(rng):
        lhs = np.array(plant.regressor(arm.g, list(q), list(qd))) @ np.array(arm.theta)
        rhs = np.array(plant.coriolis(arm, list(q), list(qd))) @ qd + np.array(plant.gravity(arm, list(q)))
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS)
def test_simulator_acceleration_solves_the_dynamics(arm, rng):
    sim = plant.Simulator(arm, 0.001, [(0.0, 0.0)] * 3)
    for q, qd in random_states(rng):
        u = rng.uniform(-10, 10, 2)
        M = np.array(plant.mass_matrix(arm, list(q)))
        rhs = u - np.array(plant.coriolis(arm, list(q), list(qd))) @ qd - np.array(plant.gravity(arm, list(q)))
        np.testing.assert_allclose(sim.accel(*q, *qd, *u), np.linalg.solve(M, rhs), rtol=1e-10, atol=1e-10)
