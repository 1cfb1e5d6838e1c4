"""Microseconds per agent-step of the in-process simulation, and why plain floats.

    .venv/bin/python benchmarks/step.py [--iterations K] [--agents N]

Prints, from one run on this machine:
  * the in-process simulation of the paper's experiment (fixed full-length
    trials, so every iteration runs S samples): wall time per agent-step, split
    into the law (control), the plant's RK4 and everything else (bus, service);
  * the plant's RK4 step in plain floats against two numpy versions of the same
    2x2 algebra (hand-written solve, np.linalg.solve), as ratios.
Record the figures in docs/benchmarks.md with the configuration printed.
"""

from __future__ import annotations

import argparse
import platform
import time
import timeit

import numpy as np

from dilic.agents import config, plant
from dilic.agents.simulate import simulate


def numpy_rk4(arm: plant.TwoLink, dt: float, solve: bool):
    """The plant's RK4 step written with numpy arrays (the alternative we measured)."""
    a, b = arm.m * arm.lc**2 + arm.I, arm.m * arm.l * arm.lc
    g1, g2, ml2 = (arm.m * arm.lc + arm.m * arm.l) * arm.g, arm.m * arm.lc * arm.g, arm.m * arm.l**2

    def f(x, u):
        q, v = x[:2], x[2:]
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        M = np.array([[a + ml2 + 2 * b * c2, a + b * c2], [a + b * c2, a]])
        h = b * s2
        C = np.array([[-h * v[1], -h * (v[0] + v[1])], [h * v[0], 0.0]])
        G = np.array([g1 * np.cos(q[0]) + g2 * np.cos(q[0] + q[1]), g2 * np.cos(q[0] + q[1])])
        r = u - C @ v - G
        if solve:
            acc = np.linalg.solve(M, r)
        else:
            det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
            acc = np.array([M[1, 1] * r[0] - M[0, 1] * r[1], M[0, 0] * r[1] - M[1, 0] * r[0]]) / det
        return np.concatenate([v, acc])

    def step(x, u0, uh, u1):
        k1 = f(x, u0)
        k2 = f(x + dt / 2 * k1, uh)
        k3 = f(x + dt / 2 * k2, uh)
        k4 = f(x + dt * k3, u1)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return step


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=20000, help="calls per micro-benchmark")
    args = ap.parse_args()

    exp = config.load(None, [f"iterations={args.iterations}", 'trial_length={kind="fixed"}'])
    marks = [time.perf_counter()]
    simulate(experiment=exp, on_trial=lambda r, rows: marks.append(time.perf_counter()))
    total = marks[-1] - marks[0]
    trials = [b - a for a, b in zip(marks[1:], marks[2:])]  # trial 2 on: no set-up in them
    per_step = min(trials) / (exp.samples * len(exp.agents))
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"config: paper experiment, {len(exp.agents)} agents, {exp.iterations} full trials of "
          f"S = {exp.samples} samples, dt = {exp.dt} s, Q-filter f_q = {exp.q_filter.f_q} Hz")
    print(f"in-process simulation: {per_step * 1e6:.1f} us per agent-step (best of trials 2-{exp.iterations}, "
          f"each including its Q-filter, report and metrics; median {np.median(trials) / (exp.samples * len(exp.agents)) * 1e6:.1f} us); "
          f"whole run {total:.2f} s of which set-up and trial 1 {marks[1] - marks[0]:.2f} s")

    arm, dt, n = plant.TwoLink(), exp.dt, args.repeat
    sim = plant.Simulator(arm, dt, [(0.1, -0.2)] * 3)
    q, qd, tau = [0.37, 0.54], [0.4, -0.1], [1.0, 2.0]
    t_float = timeit.timeit(lambda: sim.step(0, q, qd, tau), number=n) / n
    x, u = np.array(q + qd), np.array(tau) + np.array([0.1, -0.2])
    hand, lin = numpy_rk4(arm, dt, solve=False), numpy_rk4(arm, dt, solve=True)
    t_hand = timeit.timeit(lambda: hand(x, u, u, u), number=n) / n
    t_lin = timeit.timeit(lambda: lin(x, u, u, u), number=n) / n
    np.testing.assert_allclose(hand(x, u, u, u), np.concatenate(sim.step(0, q, qd, tau)), rtol=1e-12)
    # the law's step (delta, updates, torque) and the tau_l filter, as the agent calls them
    from dilic.agents.impedance import split
    from dilic.agents.law import LawParams, Link, Profiles, TrialLearner, filter_step
    gains = split([1.0, 1.0], [15.5, 15.5], [7.5, 7.5])
    learner = TrialLearner(params=LawParams(P=(10.0, 10.0)), gains=gains, P=(10.0, 10.0),
                           prev=Profiles.initial(exp.samples, 2, 3),
                           regressor=lambda q, qd: plant.regressor(9.81, q, qd), leader=None)
    own, links = (q, qd, [0.1, 0.2]), [Link(id=1, weight=1.0, eps=(-0.1, -0.1))]
    nb = [([0.3, 0.5], [0.2, 0.1], [0.0, 0.1])]
    t_law = timeit.timeit(lambda: learner.control(7, own, links, nb, [1.0, 1.0]), number=n) / n
    t_filt = timeit.timeit(lambda: filter_step([0.1, 0.2], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0], gains, dt), number=n) / n
    print(f"parts of one agent-step: law (steps 2-9) {t_law * 1e6:.2f} us, plant RK4 {t_float * 1e6:.2f} us, "
          f"tau_l filter {t_filt * 1e6:.2f} us; the rest of {per_step * 1e6:.1f} us is the service and bus "
          "(state message, inbox, trajectory buffers)")
    print(f"plant RK4 step: plain floats {t_float * 1e6:.2f} us; numpy hand-written solve "
          f"{t_hand * 1e6:.2f} us ({t_hand / t_float:.1f}x); numpy np.linalg.solve {t_lin * 1e6:.2f} us "
          f"({t_lin / t_float:.1f}x)")


if __name__ == "__main__":
    main()
