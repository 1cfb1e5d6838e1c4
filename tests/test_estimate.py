"""gamma_hat, each agent's estimate of its own impedance error, which the default law
learns from: a leader's is its gamma exactly, a follower's lags it by a sample per hop
from the nearest leader."""

import numpy as np
import pytest

from dilic.agents.transport.bus import InMemoryBus
from dilic.agents.results import read
from dilic.agents.services.simulate import simulate
from dilic.protocol.messages import AgentState

from .conftest import experiment

# a line of five led from agent 2 (agents 1 and 3 one hop away, 5 three hops), and a chord
TEAM = ["iterations=2", "dt=0.002", "T=3.0", 'trial_length={kind="fixed"}', "leaders=[2]",
        "agents=[{id=1, offset=[0.1, 0.1]}, {id=2, offset=[0.2, 0.2]}, {id=3, offset=[0.0, 0.3], arm={m=1.4}},"
        " {id=4, offset=[0.3, 0.0]}, {id=5, offset=[0.1, 0.2], arm={m=0.7, l=0.9, lc=0.45}}]",
        "edges=[[1, 2], [2, 3], [3, 4, 0.7], [4, 5], [1, 3, 1.3]]"]


@pytest.mark.parametrize("k", [1, 2])
def test_each_agents_gamma_hat_is_its_impedance_error(k, tmp_path):
    log = []
    simulate(experiment=experiment(*TEAM), out=tmp_path, engine="services", bus=InMemoryBus(log=log),
             trial_dtype="float64")  # a leader's estimate is compared with its gamma to 1e-12
    trial = read(tmp_path).trial(k)
    sent = {}
    for _, m in log:
        if isinstance(m, AgentState) and m.iteration == k and m.sample > 0:
            sent.setdefault(m.agent, {})[m.sample - 1] = m.gamma_hat  # the estimate of the sample before
    hops = {2: 0, 1: 1, 3: 1, 4: 2, 5: 3}
    for i, h in hops.items():
        gamma = trial[f"agent{i}/gamma"]
        est = np.array([sent[i][s] for s in range(len(gamma) - 1)])
        err = np.abs(est - gamma[:-1]).max()
        if h == 0:
            np.testing.assert_allclose(est, gamma[:-1], rtol=0, atol=1e-12)  # a leader knows its gamma
        else:
            # one sample of lag per hop: off by about h dt |gamma'|, a small part of gamma
            step = np.abs(np.diff(gamma, axis=0)).max()
            assert err <= h * step * (1 + 1e-9) + 1e-12, (i, err, step)
            # after the start's transient (gamma(0) = 0, then a fast rise) the lag is a small part of gamma
            late = slice(100, None)  # t >= 0.2 s
            off, size = np.sqrt(np.mean((est - gamma[:-1])[late] ** 2)), np.sqrt(np.mean(gamma[late] ** 2))
            assert off < 0.05 * size, (i, off, size)
