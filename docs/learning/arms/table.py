"""The real-arm table of docs/learning.md from a sweep over the real-arm suite.

    .venv/bin/dilic sweep docs/learning/arms --set dt=0.001,0.002 -j 2 --out runs/arms
    .venv/bin/python docs/learning/arms/table.py runs/arms [--before runs/arms-before]

Per team and dt, from each point's metrics.csv: the trials that ended early (by
cause), and the worst agent's ratios to iteration 1 that issue 20 sets as
targets: rms gamma at k = 50 (< 1 %) and k = 100 (< 0.2 %), max |gamma| at k = 50
(< 2 %). A ratio whose trial did not complete is "-" and misses its target (a
shorter trial's error is smaller only because it is shorter). ``--before``: a
sweep of the same points under other settings, whose early ends, rms k = 100 and
max k = 50 make a last column. Exits 1 when a target is missed anywhere, so that
a script can tell.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

from dilic.agents.results import early_ends, read
from dilic.agents.studies.sweep import ratio

TARGETS = {"rms50": 1e-2, "rms100": 2e-3, "max50": 2e-2}


def point_row(folder: Path) -> dict:
    res = read(folder)
    early = early_ends(res.rows)
    out = {"early": len(early.statuses), "kinds": early.by_kind, "agents": len(res.agents),
           "dt": res.experiment.dt, "n": res.experiment.n}
    for name, k, col in (("rms50", 50, "gamma_rms"), ("max50", 50, "gamma_max"), ("rms100", 100, "gamma_rms")):
        per = {i: ratio(res.rows, i, k, col) for i in res.agents}
        worst = max(per, key=lambda i: per[i] if per[i] == per[i] else math.inf)
        out[name], out[name + "_agent"] = per[worst], worst
    return out


def pc(x: float) -> str:
    return "-" if x != x else f"{100 * x:.3g} %"


def met(r: dict) -> dict:
    ok = {"none early": r["early"] == 0}
    ok.update({k: r[k] < v for k, v in TARGETS.items()})  # nan (no complete trial) < v is False
    ok["all"] = all(ok.values())
    return ok


def before(folder: Path) -> str:
    """The last column: the same point under other settings."""
    if not (folder / "metrics.csv").exists():
        return " - |"
    b = point_row(folder)
    ok = met(b)
    mark = lambda key, text: text if ok[key] else f"**{text}**"  # noqa: E731
    return f" {mark('none early', str(b['early']))}, {mark('rms100', pc(b['rms100']))}, {mark('max50', pc(b['max50']))} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("--before", type=Path, help="a sweep of the same points under other settings: a last column")
    args = ap.parse_args()
    points = sorted(p for p in args.sweep.iterdir() if (p / "metrics.csv").exists())
    lines = ["| team | N | n | dt | early ends | rms k=50 (< 1 %) | rms k=100 (< 0.2 %) | max k=50 (< 2 %) | "
             "worst agent |" + (" before: early ends, rms k=100, max k=50 |" if args.before else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|" if args.before else "")]
    count = {"none early": 0, "rms50": 0, "rms100": 0, "max50": 0, "all": 0}
    for p in points:
        m = re.match(r"(\d\d-.+?)-dt=([\d.]+)", p.name)
        team = m.group(1) if m else p.name
        r = point_row(p)
        kinds = ", ".join(f"{k} {n}" for k, n in r["kinds"].items())
        early = f"**{r['early']}** ({kinds})" if r["early"] else "0"
        ok = met(r)
        for key, v in ok.items():
            count[key] += bool(v)
        mark = lambda key, text: text if ok[key] else f"**{text}**"  # noqa: E731
        lines.append(f"| {team} | {r['agents']} | {r['n']} | {r['dt'] * 1e3:g} ms | {early} | "
                     f"{mark('rms50', pc(r['rms50']))} | {mark('rms100', pc(r['rms100']))} | "
                     f"{mark('max50', pc(r['max50']))} | {r['rms100_agent']} |" + (before(args.before / p.name)
                                                                                   if args.before else ""))
    print("\n".join(lines))
    print(f"\n{len(points)} points: no early end in {count['none early']}, rms k=50 met in {count['rms50']}, "
          f"rms k=100 in {count['rms100']}, max k=50 in {count['max50']}, every target in {count['all']}")
    sys.exit(0 if count["all"] == len(points) else 1)


if __name__ == "__main__":
    main()
