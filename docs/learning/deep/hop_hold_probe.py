"""A probe, not an option: a follower holds its first h samples at sample h's profiles.

A follower h hops from a leader learns its first h samples of each trial from a
gamma_hat that is still relative to its nearer neighbours (docs/learning.md, "Deep
graphs"). This script runs a team through dilic's own engine (the team engine, or
the services engine where the team engine does not run the arms) and, after each
trial, after the law's own steps (the Q-filter, hold_start, start_line, extend),
redraws each follower's profiles at samples s < h (+ ``--extra``):

- ``--mode hold``: they take the value of sample h;
- ``--mode line``: they continue the straight line through samples h and h + 1;
- ``--mode off``: nothing (the bytes of ``dilic simulate``).

``--min-hops`` leaves the followers nearer a leader as the law left them.
``--which`` names the profiles (default all four; a leader's r stays 0 either way).
h is the follower's hop count in the graph, which the coordinator knows. A trial of
the team that ended within h + 2 samples, or one a failed trial reverted, is left
as the law left it.

    .venv/bin/python docs/learning/deep/hop_hold_probe.py docs/learning/teams-wide/09-deep-line4-N16.toml \\
        --dt 0.001 --mode hold --out runs/hold-09
    .venv/bin/python docs/learning/suite_table.py runs/hold   # a folder of such runs
"""

from __future__ import annotations

import argparse

from dilic.agents import config
from dilic.agents.services import runner, team
from dilic.agents.services.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--dt", type=float, default=None)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--mode", choices=("off", "hold", "line"), default="hold")
    ap.add_argument("--which", default="theta,sigma,r,alpha", help="the profiles to redraw, comma-separated")
    ap.add_argument("--extra", type=int, default=0, help="redraw h + extra samples")
    ap.add_argument("--min-hops", type=int, default=1, help="redraw only the followers at least this many hops out")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    sets = [f"iterations={a.iterations}"] + ([f"dt={a.dt}"] if a.dt else [])
    e = config.load(a.config, sets)
    hops = e.graph.hops()
    which = a.which.split(",")
    learned = runner.learned_profiles

    def held(c, prof, prev, *, samples, written, status, q=None):
        p = learned(c, prof, prev, samples=samples, written=written, status=status, q=q)
        h = hops[c.agent] + a.extra
        if a.mode != "off" and hops[c.agent] >= max(1, a.min_hops) and samples > h + 2 and p is not prev:
            for name in which:
                x = getattr(p, name)
                if a.mode == "hold":
                    x[:h] = x[h]
                else:
                    for s in range(h - 1, -1, -1):
                        x[s] = 2 * x[s + 1] - x[s + 2]
        return p

    runner.learned_profiles = team.learned_profiles = held
    simulate(experiment=e, out=a.out)


if __name__ == "__main__":
    main()
