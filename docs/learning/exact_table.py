"""Where the paper's exact law holds: per point of a sweep run with the exact law,
the trials that ended early, the first of them, and the worst agent's rms gamma at
k = 10 against k = 1 (the trials before the first early end learn as the paper's law
does).

    .venv/bin/python docs/learning/leave_out.py teams "the exact"
    .venv/bin/python docs/learning/exact_table.py runs/leave-out/teams/the-exact-law--all-of-them
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from dilic.agents.results import early_ends, read
from dilic.agents.studies.sweep import ratio


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path)
    args = ap.parse_args()
    print("| team | N | 1 ms: early ends (first at k) | 1 ms: rms k=10 | 2 ms: early ends (first at k) | 2 ms: rms k=10 |")
    print("|---|---|---|---|---|---|")
    cells: dict[str, dict] = {}
    for p in sorted(q for q in args.sweep.iterdir() if (q / "metrics.csv").exists()):
        m = re.match(r"(\d\d-.+?)-dt=([\d.]+)", p.name)
        res = read(p)
        early = early_ends(res.rows)
        ks = sorted({int(r["iteration"]) for r in res.rows if r["status"] != "complete"})
        r10 = max((ratio(res.rows, i, 10, "gamma_rms") for i in res.agents),
                  key=lambda x: x if x == x else math.inf)
        cell = cells.setdefault(m.group(1), {"N": len(res.agents)})
        cell[m.group(2)] = (f"{len(early.statuses)}" + (f" ({ks[0]})" if ks else ""),
                            "-" if r10 != r10 else f"{100 * r10:.3g} %")
    held = {dt: 0 for dt in ("0.001", "0.002")}
    for team, c in cells.items():
        row = [team, str(c["N"])]
        for dt in ("0.001", "0.002"):
            e, r = c.get(dt, ("", ""))
            held[dt] += e == "0"
            row += [e, r]
        print("| " + " | ".join(row) + " |")
    print(f"\n{len(cells)} teams: no early end in 100 iterations at 1 ms on {held['0.001']}, at 2 ms on {held['0.002']}")


if __name__ == "__main__":
    main()
