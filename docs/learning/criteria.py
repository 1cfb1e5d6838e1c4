"""The four targets of the learning study, per variant, from docs/learning/data/*.csv.

    .venv/bin/python docs/learning/criteria.py [VARIANT ...]
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

DATA = Path(__file__).parent / "data"


def load(name: str) -> dict[int, dict[int, dict]]:
    """rows by agent, then iteration"""
    out: dict[int, dict[int, dict]] = {}
    with open(DATA / f"{name}.csv") as f:
        for r in csv.DictReader(f):
            out.setdefault(int(r["agent"]), {})[int(r["iteration"])] = r
    return out


def criteria(name: str) -> dict[str, object]:
    by = load(name)
    res: dict[str, object] = {}
    for a, rs in sorted(by.items()):
        f = lambda k, c: float(rs[k][c]) if k in rs else float("nan")  # noqa: E731
        last = max(rs)
        res[a] = {
            "rms10": f(10, "gamma_rms") / f(1, "gamma_rms"),
            "max50": f(50, "gamma_max") / f(1, "gamma_max"),
            "rms100": f(100, "gamma_rms") / f(1, "gamma_rms"),
            "worst_max_after_50": max(float(r["gamma_max"]) for k, r in rs.items() if k >= 50) / f(1, "gamma_max"),
            "rms_last": f(last, "gamma_rms") / f(1, "gamma_rms"),
            "last": last,
            "early": sum(r["status"] != "complete" for r in rs.values()),
        }
    return res


def main() -> None:
    names = sys.argv[1:] or sorted(p.stem for p in DATA.glob("*.csv"))
    print(f"{'variant':>14} {'agent':>5} {'rms10':>8} {'max50':>8} {'rms100':>8} {'maxmax>=50':>10} {'rmsLast':>8} {'K':>4} early")
    for n in names:
        for a, c in criteria(n).items():
            print(f"{n:>14} {a:>5} {100*c['rms10']:7.2f}% {100*c['max50']:7.3f}% {100*c['rms100']:7.3f}% "
                  f"{100*c['worst_max_after_50']:9.3f}% {100*c['rms_last']:7.3f}% {c['last']:>4} {c['early']}")




def paper_figures(path: str | Path) -> None:
    """The four figures of the paper's section 9, from a run's metrics.csv."""
    import statistics

    by: dict[int, dict[int, dict]] = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            by.setdefault(int(r["agent"]), {})[int(r["iteration"])] = r
    for a, rs in sorted(by.items()):
        g = {k: float(r["gamma_mean"]) for k, r in rs.items()}
        below = next((k for k in sorted(g) if g[k] < 0.05 * g[1]), None)
        succ = statistics.median(g[k + 1] / g[k] for k in range(15, 50) if k + 1 in g)
        mx = 1 - float(rs[50]["gamma_max"]) / float(rs[1]["gamma_max"])
        t40, t50 = float(rs[40]["tau_l2"]), float(rs[50]["tau_l2"])
        L40, L50 = float(rs[40]["trial_length"]), float(rs[50]["trial_length"])
        print(f"agent {a}: mean error below 5 % of k=1 from k = {below}; median successive ratio k >= 15: {succ:.2f}; "
              f"max |gamma| down {100 * mx:.1f} % from k = 1 to 50; tau L2 ratio k=50/k=40: {t50 / t40:.2f} "
              f"(per unit trial length: {(t50 / L50 ** 0.5) / (t40 / L40 ** 0.5):.2f})")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--paper"]:
        paper_figures(sys.argv[2])
    else:
        main()
