"""The team suite of docs/learning.md: 25 teams drawn from one seed, one TOML file each.

    .venv/bin/python docs/learning/teams/generate.py [--seed 2026] [--out docs/learning/teams]

The paper's pair, then four teams of each graph kind (line, ring, star, tree,
complete, random connected), N = 2 to 8 agents, one to three leaders placed
anywhere, weights a_ij in [0.5, 1.5], mixed arms (m in [0.5, 2] kg, l in
[0.8, 1.2] m, lc = l / 2, I in [0.3, 0.9] kg m^2), offsets in [-0.2, 0.3] rad,
and the paper's mixture of trial lengths or a uniform one. The sample time is
not in the files: the sweep sets it (dt = 1 ms and 2 ms). The teams were drawn,
not chosen: the same seed gives the same files, and no team was edited.

    .venv/bin/python docs/learning/teams/generate.py --extended [--seed 2028] [--out docs/learning/teams-wide]

The extension of issue 20, apart so that the suite above stays as it was: six
teams of arms past the suite's ranges (m in [0.3, 3] kg, lc in [0.3, 0.7] l, I in
[0.1, 1.5] kg m^2, a_ij in [0.2, 3]), four deep chains (a line of 10-16 agents led
from one end: depth 9-15) and four large teams (10-16 agents: ring, star, tree,
random), 100 iterations each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dilic.agents import config
from dilic.agents.config.tomlout import dumps

KINDS = ("line", "ring", "star", "tree", "complete", "random")
SIZES = {"line": (2, 8), "ring": (3, 8), "star": (3, 8), "tree": (4, 8), "complete": (2, 6), "random": (4, 8)}


def edges_of(kind: str, N: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    ids = list(range(1, N + 1))
    if kind == "line" or (kind == "ring" and N < 3):  # a ring of two is a line
        return [(i, i + 1) for i in ids[:-1]]
    if kind == "ring":
        return [(i, i + 1) for i in ids[:-1]] + [(1, N)]
    if kind == "star":  # the centre is drawn like anything else
        c = int(rng.integers(1, N + 1))
        return [(min(c, j), max(c, j)) for j in ids if j != c]
    if kind == "tree":  # a random recursive tree: each new node hangs on an earlier one
        return [(int(rng.integers(1, j)), j) for j in ids[1:]]
    if kind == "complete":
        return [(i, j) for i in ids for j in ids if i < j]
    # random connected: a random tree plus each other pair with probability 0.3
    tree = {(int(rng.integers(1, j)), j) for j in ids[1:]}
    extra = {(i, j) for i in ids for j in ids if i < j and (i, j) not in tree and rng.random() < 0.3}
    return sorted(tree | extra)


# the suite's ranges, and the extension's arms past them
SUITE = {"m": (0.5, 2.0), "lc": None, "I": (0.3, 0.9), "a": (0.5, 1.5)}
WIDE = {"m": (0.3, 3.0), "lc": (0.3, 0.7), "I": (0.1, 1.5), "a": (0.2, 3.0)}


def team(kind: str, index: int, rng: np.random.Generator, ranges: dict = SUITE, size: tuple[int, int] | None = None,
         leaders: list[int] | None = None, prefix: str = "", iterations: int = 300) -> dict:
    lo, hi = size or SIZES[kind]
    N = int(rng.integers(lo, hi + 1))
    edges = edges_of(kind, N, rng)
    if leaders is None:
        leaders = sorted(int(x) for x in rng.choice(np.arange(1, N + 1), size=int(rng.integers(1, min(3, N) + 1)),
                                                     replace=False))
    agents = []
    for i in range(1, N + 1):
        # drawn in this order (l, offset, m, lc, I): the suite's files stay as they were drawn
        l = float(np.round(rng.uniform(0.8, 1.2), 3))
        offset = [float(x) for x in np.round(rng.uniform(-0.2, 0.3, 2), 3)]
        arm = {"m": float(np.round(rng.uniform(*ranges["m"]), 3)), "l": l}
        # the suite's lc is l / 2, not drawn
        arm["lc"] = l / 2 if ranges["lc"] is None else float(np.round(rng.uniform(*ranges["lc"]) * l, 3))
        arm["I"] = float(np.round(rng.uniform(*ranges["I"]), 3))
        agents.append({"id": i, "offset": offset, "arm": arm})
    trial = {"kind": "mixture"} if rng.random() < 0.5 else {"kind": "uniform", "low": 6.0, "high": 12.0}
    return {"name": f"{prefix}{kind}{index}-N{N}", "agents": agents,
            "edges": [[a, b, float(np.round(rng.uniform(*ranges["a"]), 3))] for a, b in edges],
            "leaders": leaders, "trial_length": trial, "iterations": iterations}


def extended(rng: np.random.Generator) -> list[dict]:
    """Issue 20's extension: wide arms, deep chains, large teams."""
    teams = [team(kind, k, rng, WIDE, prefix="wide-", iterations=100)
             for k, kind in enumerate(("line", "ring", "star", "tree", "complete", "random"), 1)]
    teams += [team("line", k, rng, size=(10, 16), leaders=[1], prefix="deep-", iterations=100) for k in range(1, 5)]
    teams += [team(kind, k, rng, size=(10, 16), prefix="large-", iterations=100)
              for k, kind in enumerate(("ring", "star", "tree", "random"), 1)]
    return teams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--extended", action="store_true", help="issue 20's extension (wide arms, deep chains, large teams)")
    ap.add_argument("--seed", type=int, default=None, help="default: 2026, or 2028 with --extended")
    ap.add_argument("--out", type=Path, default=None, help="default: this folder, or ../teams-wide with --extended")
    args = ap.parse_args()
    seed = args.seed if args.seed is not None else (2028 if args.extended else 2026)
    out = args.out or (Path(__file__).parent.parent / "teams-wide" if args.extended else Path(__file__).parent)
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    if args.extended:
        teams, what, flag = extended(rng), "the suite's extension", " --extended"
    else:
        teams = [{"name": "paper", "iterations": 300}]
        teams += [team(kind, k, rng) for kind in KINDS for k in range(1, 5)]
        what, flag = "the suite", ""
    for n, data in enumerate(teams):
        exp = config.parse(data)  # refuses a bad team before writing anything
        path = out / f"{n:02d}-{exp.name}.toml"
        path.write_text(f"# team {n} of {what} (docs/learning/teams/generate.py{flag} --seed {seed})\n" + dumps(data))
        print(path, f"N = {len(exp.agents)}, leaders {exp.leaders}, {len(exp.edges)} edges")


if __name__ == "__main__":
    main()
