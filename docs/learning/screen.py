"""The screening table of docs/learning.md: the default built up one setting at a time.

    .venv/bin/python docs/learning/screen.py [--out runs/screen] [variant ...]

Each variant is one `dilic sweep` of the screening teams at dt = 1 ms and 2 ms,
100 iterations (about 2 minutes each on this 2-core machine); a variant whose
sweep folder is complete is not run again. Then one row per variant: how many of
the 22 points had no early end and met each target (worst agent, as in
suite_table.py), and the worst point's ratios.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

from suite_table import TARGETS, pc, point_row  # noqa: E402 (beside this file)

HERE = Path(__file__).parent
# The first six: a spread of kinds and sizes; the last five: the teams of the full
# suite that still missed a target with eta_theta = 0.5 (every one's worst agent a leader).
TEAMS = ["00-paper", "03-line3-N2", "05-ring1-N8", "12-star4-N8", "16-tree4-N8", "18-complete2-N4",
         "08-ring4-N7", "10-star2-N8", "14-tree2-N5", "15-tree3-N6", "19-complete3-N4"]
PREVIOUS = ["gains.estimate=false", "gains.hold_start=false", "gains.extend=false", "gains.eta_theta=0.1",
            "gains.eta_sigma=0.1", "gains.dt_ref=0.001"]
VARIANTS = {  # name: settings on top of today's default; each row adds one change to the one above
    "previous default (learns from c_i delta)": PREVIOUS,
    "+ learns from gamma_hat": ["gains.hold_start=false", "gains.extend=false", "gains.eta_theta=0.1",
                                "gains.eta_sigma=0.1", "gains.dt_ref=0.001"],
    "+ rates not scaled by dt": ["gains.hold_start=false", "gains.extend=false", "gains.eta_theta=0.1",
                                 "gains.eta_sigma=0.1"],
    "+ hold_start": ["gains.extend=false", "gains.eta_theta=0.1", "gains.eta_sigma=0.1"],
    "+ eta_theta 0.5": ["gains.extend=false", "gains.eta_sigma=0.1"],
    "+ eta_sigma 1": ["gains.extend=false"],
    "+ extend (the default)": [],
    "default, eta_theta 1": ["gains.eta_theta=1"],
    "default, eta_sigma 10": ["gains.eta_sigma=10"],
    "default, P 10 -> 30 over 20": ["gains.P_final=30", "gains.P_ramp=20"],
}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name).strip("-")[:40]


def run(name: str, out: Path) -> Path:
    folder = out / slug(name)
    files = [str(HERE / "teams" / f"{t}.toml") for t in TEAMS]
    fixes = [a for f in ["iterations=100", *VARIANTS[name]] for a in ("--fix", f)]
    if (folder / "summary.csv").exists():
        return folder
    cmd = [sys.executable, "-m", "dilic.cli.main", "sweep", *files, "--set", "dt=0.001,0.002", *fixes, "-j", "2"]
    cmd += ["--resume", str(folder)] if folder.exists() else ["--out", str(folder)]
    subprocess.run(cmd, check=False)
    return folder


def row(name: str, folder: Path) -> str:
    rs = [point_row(p) for p in sorted(folder.iterdir()) if (p / "metrics.csv").exists()]
    clean = [r for r in rs if not r["early"]]
    met = {k: sum(1 for r in clean if r[k] == r[k] and r[k] < TARGETS[k]) for k in ("rms100", "max50")}
    every = sum(1 for r in clean if all(r[k] == r[k] and r[k] < TARGETS[k] for k in ("rms100", "max50")))
    worst = {k: max((r[k] if r[k] == r[k] else math.inf) for r in rs) for k in ("rms100", "max50")}
    return (f"| {name} | {len(clean)} | {sum(r['early'] for r in rs)} | {met['max50']} | {met['rms100']} | {every} "
            f"| {pc(worst['max50']) if worst['max50'] < math.inf else '-'} "
            f"| {pc(worst['rms100']) if worst['rms100'] < math.inf else '-'} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/screen"))
    ap.add_argument("variants", nargs="*", help="names (or unique prefixes) of the variants; default all")
    args = ap.parse_args()
    names = [n for n in VARIANTS if not args.variants or any(n.startswith(v) for v in args.variants)]
    folders = {n: run(n, args.out) for n in names}
    print(f"| variant ({2 * len(TEAMS)} points: {len(TEAMS)} teams x 2 dt, 100 iterations) | no early end "
          "| early-ended trials | max k=50 < 1 % | rms k=100 < 0.1 % | every target | worst max k=50 | worst rms k=100 |")
    print("|---|---|---|---|---|---|---|---|")
    for n, f in folders.items():
        print(row(n, f))


if __name__ == "__main__":
    main()
