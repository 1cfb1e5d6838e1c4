"""The table of docs/learning.md from a sweep over the team suite.

    .venv/bin/dilic sweep docs/learning/teams --set dt=0.001,0.002 -j 2 --out runs/suite
    .venv/bin/python docs/learning/suite_table.py runs/suite [--markdown]

Per team and dt, from each point's metrics.csv: the trials that ended early (by
cause), and the worst agent's ratios to iteration 1 that issue 8 sets as
targets: rms gamma at k = 100 (< 0.1 %), max |gamma| at k = 50 (< 1 %), rms
gamma at k = 10 (< 5 %, the paper's pair), and at the last iteration. A ratio
whose trial did not complete is shown as "-" (a shorter trial's error is
smaller only because it is shorter).
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from dilic.agents.results import early_ends, read
from dilic.agents.studies.sweep import ratio

TARGETS = {"rms100": 1e-3, "max50": 1e-2, "rms10": 5e-2}


def point_row(folder: Path) -> dict:
    res = read(folder)
    early = early_ends(res.rows)
    last = max(res.iterations)
    out = {"early": len(early.statuses), "kinds": early.by_kind, "failures": early.failures,
           "iterations": len(res.iterations), "agents": len(res.agents)}
    for name, k, col in (("rms10", 10, "gamma_rms"), ("max50", 50, "gamma_max"), ("rms100", 100, "gamma_rms"),
                         ("rms_last", last, "gamma_rms")):
        per = {i: ratio(res.rows, i, k, col) for i in res.agents}
        worst = max(per, key=lambda i: per[i] if per[i] == per[i] else math.inf)
        out[name], out[name + "_agent"] = per[worst], worst
    return out


def pc(x: float) -> str:
    return "-" if x != x else f"{100 * x:.3g} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    points = sorted(p for p in args.sweep.iterdir() if (p / "metrics.csv").exists())
    lines = ["| team | N | dt | early ends | rms k=10 | max k=50 (< 1 %) | rms k=100 (< 0.1 %) | rms k=300 | worst agent |",
             "|---|---|---|---|---|---|---|---|---|"]
    met = {"none early": 0, "max50": 0, "rms100": 0, "all": 0}
    for p in points:
        m = re.match(r"(\d\d-.+?)-dt=([\d.]+)", p.name)
        team = m.group(1) if m else p.name
        dt = read(p).experiment.dt
        r = point_row(p)
        kinds = ", ".join(f"{k} {n}" for k, n in r["kinds"].items())
        early = f"**{r['early']}** ({kinds})" if r["early"] else "0"
        ok = {"none early": r["failures"] == 0 and r["early"] == 0, "max50": r["max50"] < TARGETS["max50"],
              "rms100": r["rms100"] < TARGETS["rms100"]}
        ok["all"] = all(ok.values())
        for key, v in ok.items():
            met[key] += bool(v)
        lines.append(f"| {team} | {r['agents']} | {dt * 1e3:g} ms | {early} | {pc(r['rms10'])} | "
                     f"{pc(r['max50'])} | {pc(r['rms100'])} | {pc(r['rms_last'])} | {r['rms100_agent']} |")
    print("\n".join(lines))
    print(f"\n{len(points)} points: no early end in {met['none early']}, max k=50 target met in {met['max50']}, "
          f"rms k=100 target met in {met['rms100']}, every target in {met['all']}")


if __name__ == "__main__":
    main()
