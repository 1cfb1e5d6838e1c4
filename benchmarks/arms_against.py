"""The URDF pairs of examples/ in the team engine, this tree against a commit, in one run.

    .venv/bin/python benchmarks/arms_against.py [--rev HEAD] [--rounds 3] [--iterations 5]

Checks out REV into a temporary git worktree and runs, in turns (REV, this tree,
REV, ...: the machine's noise falls on both alike), a fresh process that
simulates each example pair (examples/three_link.toml, examples/panda.toml) with
full-length trials in the team engine and prints its us per agent-step, best of
trials 2-K. Prints each side's best of the rounds and their ratio.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("three_link", "panda")
CODE = """
import sys, time
from pathlib import Path
import numpy as np
from dilic.agents import config
from dilic.agents.services.simulate import simulate
for name in sys.argv[2:]:
    exp = config.load(Path(sys.argv[1]) / f"{name}.toml", [f"iterations={ITER}", 'trial_length={kind="fixed"}'])
    marks = [time.perf_counter()]
    simulate(experiment=exp, engine="team", on_trial=lambda r, rows: marks.append(time.perf_counter()))
    print(name, float(np.diff(marks[1:]).min() / (exp.samples * len(exp.agents)) * 1e6), flush=True)
"""


def figures(pythonpath: str | None, iterations: int) -> dict[str, float]:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, "-c", CODE.replace("ITER", str(iterations)), str(ROOT / "examples"),
                          *ARMS], capture_output=True, text=True, env=env, check=True).stdout
    return {name: float(v) for name, v in (line.split() for line in out.splitlines() if line)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), args.rev], check=True,
                       capture_output=True)
        try:
            pkg = Path(tmp) / "pkg" / "dilic"  # dilic.<folder> mapped onto the worktree's folders
            pkg.mkdir(parents=True)
            for folder in ("agents", "protocol", "cli"):
                (pkg / folder).symlink_to(tree / folder)
            seen: dict[str, dict[str, list[float]]] = {"rev": {}, "tree": {}}
            for _ in range(args.rounds):
                for side, path in (("rev", str(pkg.parent)), ("tree", None)):
                    for name, v in figures(path, args.iterations).items():
                        seen[side].setdefault(name, []).append(v)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
    print(f"us per agent-step, team engine, full 12 s trials, 2 agents, best of trials 2-{args.iterations}, "
          f"best of {args.rounds} rounds in turns:")
    for name in ARMS:
        old, new = min(seen["rev"][name]), min(seen["tree"][name])
        print(f"  {name:11s} {args.rev}: {old:.2f}   this tree: {new:.2f}   ({old / new:.2f}x)")


if __name__ == "__main__":
    main()
