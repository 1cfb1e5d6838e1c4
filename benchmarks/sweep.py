"""dilic sweep with -j 2 against -j 1 on a grid of equal points, in one run.

    .venv/bin/python benchmarks/sweep.py [--points 8] [--iterations 20] [--rounds 2]

The grid is the paper's experiment with full-length trials for seeds 0..points-1
(with full-length trials the seed changes no work: every point runs the same
samples). The two settings run in ABBA order (-j 1, -j 2, -j 2, -j 1, ...) so
that the machine's drift falls on both. Prints each wall time and the ratio of
the sums. Target (issue 8): -j 2 at most 0.6 of -j 1 on this 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

DILIC = Path(__file__).resolve().parent.parent / ".venv" / "bin" / "dilic"


def sweep(jobs: int, points: int, iterations: int, out: Path) -> float:
    cmd = [str(DILIC), "sweep", "--seeds", f"0-{points - 1}", "--fix", f"iterations={iterations}",
           "--fix", 'trial_length={kind="fixed"}', "-j", str(jobs), "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "COLUMNS": "200"})
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=2, help="ABBA rounds")
    args = ap.parse_args()
    print(f"{os.cpu_count()} cores; grid: the paper's experiment, {args.points} points of {args.iterations} "
          "full-length trials each")
    times: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        sweep(2, 1, 1, Path(tmp) / "warm")  # the numba cache and the imports, once
        n = 0
        for r in range(args.rounds):
            for jobs in ((1, 2, 2, 1) if r % 2 == 0 else (2, 1, 1, 2)):
                n += 1
                t = sweep(jobs, args.points, args.iterations, Path(tmp) / f"s{n}")
                times[jobs].append(t)
                print(f"  -j {jobs}: {t:.1f} s")
    s1, s2 = sum(times[1]), sum(times[2])
    print(f"-j 1 total {s1:.1f} s, -j 2 total {s2:.1f} s: -j 2 takes {s2 / s1:.2f} of -j 1's time (target <= 0.6)")


if __name__ == "__main__":
    main()
