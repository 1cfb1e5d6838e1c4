"""Each setting of the default left out, one at a time, on a whole suite (issue 26).

    .venv/bin/python docs/learning/leave_out.py teams [--out runs/leave-out] [variant ...]
    .venv/bin/python docs/learning/leave_out.py arms  [--out runs/leave-out] [variant ...]

Each variant is one `dilic sweep` of the suite's every team at dt = 1 ms and
2 ms, 100 iterations, with today's default but one setting put back to the
paper's (the last row: all of them, `--exact-law`). A variant whose sweep folder
is complete is not run again; an unfinished one is resumed. Then one row per
variant: the points with no early end, the early-ended trials, the points that
met every target of the suite (the two-link suite's: rms k = 100 < 0.1 %, max
k = 50 < 1 %; the real-arm suite's: rms k = 50 < 1 %, rms k = 100 < 0.2 %, max
k = 50 < 2 %), and against the default: the points that met every target under
the default and miss one here (lost), and the converse (gained), by name.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE / "arms"))
import suite_table  # noqa: E402 (beside this file)
import table as arms_table  # noqa: E402

# The exact law as `--exact-law` sets it (agents/config/experiment.py load), for a sweep's --fix.
EXACT = ["gains.P_final=10", "gains.P_ramp=0", "gains.normalise=false", "gains.dt_ref=0", "gains.loop_gain=0",
         "gains.estimate=false", "gains.hold_start=false", "gains.extend=false", 'gains.input_scale="unit"',
         "gains.eta_theta=0.1", "gains.eta_sigma=0.1", "q_filter.f_q=0"]
VARIANTS = {  # name: settings on top of today's default
    "default": [],
    "normalise false (c_i = 1)": ["gains.normalise=false"],
    "loop_gain 0 (no bound)": ["gains.loop_gain=0"],
    "loop_gain 0.2": ["gains.loop_gain=0.2"],
    "hold_start false": ["gains.hold_start=false"],
    "extend false": ["gains.extend=false"],
    "estimate false (learns from delta)": ["gains.estimate=false"],
    "no Q-filter (f_q 0)": ["q_filter.f_q=0"],
    "eta_theta 0.1 (the paper's)": ["gains.eta_theta=0.1"],
    "eta_sigma 0.1 (the paper's)": ["gains.eta_sigma=0.1"],
    'input_scale "unit" (URDF arms)': ['gains.input_scale="unit"'],
    "the exact law (all of them)": EXACT,
}
SUITES = {"teams": (HERE / "teams", suite_table.TARGETS, ("rms100", "max50")),
          "arms": (HERE / "arms", arms_table.TARGETS, ("rms50", "rms100", "max50"))}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name).strip("-")[:40]


def run(suite: str, name: str, out: Path) -> Path:
    folder = out / suite / slug(name)
    if (folder / "summary.csv").exists():
        return folder
    fixes = [a for f in ["iterations=100", *VARIANTS[name]] for a in ("--fix", f)]
    cmd = [sys.executable, "-m", "dilic.cli.main", "sweep"]
    if folder.exists():  # the grid is the folder's (sweep.json)
        cmd += ["--resume", str(folder)]
    else:
        cmd += [str(SUITES[suite][0]), "--set", "dt=0.001,0.002", *fixes, "-j", "2", "--out", str(folder)]
    folder.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(cmd, check=False)
    return folder


def outcomes(suite: str, folder: Path) -> dict[str, dict]:
    """Per point (folder name): its row, and whether it met every target."""
    _, targets, keys = SUITES[suite]
    row = suite_table.point_row if suite == "teams" else arms_table.point_row
    res = {}
    for p in sorted(folder.iterdir()):
        if (p / "metrics.csv").exists():
            r = row(p)
            r["every"] = not r["early"] and all(r[k] < targets[k] for k in keys)  # nan < x is False
            res[p.name] = r
    return res


def short(point: str) -> str:
    team, _, dt = point.rpartition("-dt=")
    return f"{team.split('-')[0]}@{float(dt) * 1e3:g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", choices=sorted(SUITES))
    ap.add_argument("--out", type=Path, default=Path("runs/leave-out"))
    ap.add_argument("--table-only", action="store_true", help="run nothing: the table of the folders there")
    ap.add_argument("variants", nargs="*", help="names (or unique prefixes) of the variants; default all")
    args = ap.parse_args()
    names = [n for n in VARIANTS if n == "default" or not args.variants or any(n.startswith(v) for v in args.variants)]
    if args.suite == "teams":
        names = [n for n in names if not n.startswith("input_scale")]  # two-link arms: D = I already
    folders = {n: (args.out / args.suite / slug(n)) if args.table_only else run(args.suite, n, args.out) for n in names}
    got = {n: outcomes(args.suite, f) for n, f in folders.items() if f.exists()}
    base = got.get("default", {})
    _, _, keys = SUITES[args.suite]
    print(f"| variant ({len(base)} points, 100 iterations) | no early end | early-ended trials | every target "
          "| worst " + " | worst ".join(k for k in keys) + " | lost against the default | gained |")
    print("|---|---|---|---|" + "---|" * len(keys) + "---|---|")
    for n, res in got.items():
        clean = [r for r in res.values() if not r["early"]]
        worst = {k: max((r[k] if r[k] == r[k] else math.inf) for r in res.values()) for k in keys}
        lost = [short(p) for p, r in res.items() if base.get(p, {}).get("every") and not r["every"]]
        gained = [short(p) for p, r in res.items() if p in base and not base[p]["every"] and r["every"]]
        missing = len(base) - len(res) if n != "default" else 0
        note = f" ({missing} points not run)" if missing > 0 else ""
        print(f"| {n}{note} | {len(clean)} | {sum(r['early'] for r in res.values())} "
              f"| {sum(r['every'] for r in res.values())} | "
              + " | ".join(suite_table.pc(worst[k]) if worst[k] < math.inf else "-" for k in keys)
              + f" | {len(lost)}: {' '.join(lost) or '-'} | {len(gained)}: {' '.join(gained) or '-'} |")


if __name__ == "__main__":
    main()
