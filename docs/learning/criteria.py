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


if __name__ == "__main__":
    main()
