"""A probe, not an option: what the followers would learn from their exact gamma.

A follower learns theta, sigma, r and alpha from gamma_hat_i, which lags gamma_i by one
sample per hop; in the first h samples of a trial a follower h hops from a leader
learns only relative to its nearer neighbours (docs/learning.md, "Deep graphs"). This
script runs a two-link team through the services engine unchanged, records each
follower's profiles before each sample's update, its regressor and its taubar, and
after each trial, before the Q-filter, recomputes the updates of the samples the trial
ran from the exact gamma_i(t_s) (from the recorded state and the reference, which only
the coordinator knows): theta, sigma and r (``--mode theta``), or alpha too
(``--mode all``). The in-trial law, and so the torques of every trial, are as they
are. ``--mode off`` writes the bytes of ``dilic simulate`` (the hooks change nothing).

It answers whether an estimate that delivers gamma_i after the trial is worth
building (each agent could send, with its state, its exact gamma of h_j samples
before, which it knows by then, and correct its learning after the trial), before
anyone builds it:

    .venv/bin/python docs/learning/deep/exact_gamma_probe.py docs/learning/teams-wide/07-deep-line2-N16.toml \\
        --dt 0.002 --iterations 50 --mode theta --out runs/probe-07

It prints the worst agent's max |gamma| and rms gamma at k = 10, 50 and 100 as % of
k = 1 (metrics.csv's gamma_max and gamma_rms), and the early ends.
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

from dilic.agents import config
from dilic.agents.core import impedance, kernels
from dilic.agents.services import runner as rn
from dilic.agents.services import stepper as st
from dilic.agents.services.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--mode", choices=("off", "theta", "all"), default="theta")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    e = config.load(a.config, [f"dt={a.dt}", f"iterations={a.iterations}"])
    if any(x.arm.model != "two_link" for x in e.agents) or e.arm.model != "two_link":
        raise SystemExit("the probe is written for the two-link arm (its regressor, D = 1)")
    S, dt = e.samples, e.dt
    offset = {x.id: np.array(x.offset) for x in e.agents}
    ref = np.array([[e.reference.value(s * dt, 0), e.reference.value(s * dt, 1)] for s in range(S)])
    rec: dict[int, dict] = {}
    trajs: dict[int, np.ndarray] = {}
    check: list[float] = []

    step0 = st.Stepper.step

    def step(self, t, s):
        r = rec.get(self.agent)
        if r is None or r["k"] != t.iteration:
            n, p = t.prof.sigma.shape[1], t.prof.theta.shape[1]
            r = rec[self.agent] = dict(k=t.iteration, rates=t.rates.copy(), th=np.zeros((S, p)), sg=np.zeros((S, n)),
                                       rr=np.zeros((S, n)), al=np.zeros(S), Psi=np.zeros((S, n, p)),
                                       tb=np.zeros((S, n)), gh=np.zeros((S, n)))
        r["th"][s], r["sg"][s], r["rr"][s], r["al"][s] = t.prof.theta[s], t.prof.sigma[s], t.prof.r[s], t.prof.alpha[s]
        kernels.two_link_regressor(self.arm.g, t.X[0, 0].copy(), t.X[0, 1].copy(), r["Psi"][s])
        end = step0(self, t, s)
        # taubar from step 9 (D = 1): tau = tau_e - alpha taubar
        r["tb"][s] = (self.tables.tab[2 * s, 0] - t.traj[s, 3]) / t.prof.alpha[s]
        r["gh"][s] = self.out[3]
        return end

    learned0 = rn.learned_profiles

    def learned(c, prof, prev, *, samples, written, status, q=None):
        r = rec.get(c.agent)
        if a.mode != "off" and c.leader is None and r is not None and samples > 0:
            x = trajs[c.agent][:samples]
            lam = np.array(impedance.split(*e.impedance.at(r["k"])).lam)
            g = x[:, 2] + (x[:, 1] - ref[:samples, 1]) + lam * (x[:, 0] - ref[:samples, 0] - offset[c.agent])
            ra = r["rates"]  # eta_alpha, eta_theta, eta_sigma, eta_r, alpha_min, alpha_max, bounds
            redo = np.clip(r["al"][:samples] + ra[0] * np.sum(r["gh"][:samples] * r["tb"][:samples], axis=1),
                           ra[4], ra[5])
            check.append(float(np.max(np.abs(redo - prof.alpha[:samples]))))  # the records are the law's
            prof.theta[:samples] = np.clip(
                r["th"][:samples] - ra[1] * np.einsum("sjk,sj->sk", r["Psi"][:samples], g), -ra[6], ra[6])
            prof.sigma[:samples] = np.clip(r["sg"][:samples] - ra[2] * g, -ra[7], ra[7])
            prof.r[:samples] = np.clip(r["rr"][:samples] - ra[3] * g, -ra[8], ra[8])
            if a.mode == "all":
                prof.alpha[:samples] = np.clip(
                    r["al"][:samples] + ra[0] * np.sum(g * r["tb"][:samples], axis=1), ra[4], ra[5])
        return learned0(c, prof, prev, samples=samples, written=written, status=status, q=q)

    finish0 = rn.TrialRunner.finish

    def finish(self, samples, status, *, next_trial=False):
        trajs[self.config.agent] = self.trial.traj
        return finish0(self, samples, status, next_trial=next_trial)

    st.Stepper.step, rn.learned_profiles, rn.TrialRunner.finish = step, learned, finish
    rows = simulate(experiment=e, engine="services", out=a.out)
    with open(f"{a.out}/metrics.csv") as f:
        m = {(int(r["iteration"]), int(r["agent"])): (float(r["gamma_max"]), float(r["gamma_rms"]))
             for r in csv.DictReader(f)}
    for k in sorted({min(k, a.iterations) for k in (10, 50, 100)}):
        mx = max((m[k, x.id][0] / m[1, x.id][0], x.id) for x in e.agents)
        rms = max((m[k, x.id][1] / m[1, x.id][1], x.id) for x in e.agents)
        print(f"k = {k}: max {100 * mx[0]:.3g} % (agent {mx[1]}), rms {100 * rms[0]:.3g} % (agent {rms[1]})")
    early = sum(1 for r in rows if r["agent"] == e.agents[0].id and r["status"] != "complete")
    redo = f"; the recorded updates redo the law's alpha to {max(check):.2g}" if check else ""
    print(f"early ends: {early}{redo}")


if __name__ == "__main__":
    main()
