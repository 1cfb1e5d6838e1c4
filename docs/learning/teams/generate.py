"""The team suite of docs/learning.md: 25 teams drawn from one seed, one TOML file each.

    .venv/bin/python docs/learning/teams/generate.py [--seed 2026] [--out docs/learning/teams]

The paper's pair, then four teams of each graph kind (line, ring, star, tree,
complete, random connected), N = 2 to 8 agents, one to three leaders placed
anywhere, weights a_ij in [0.5, 1.5], mixed arms (m in [0.5, 2] kg, l in
[0.8, 1.2] m, lc = l / 2, I in [0.3, 0.9] kg m^2), offsets in [-0.2, 0.3] rad,
and the paper's mixture of trial lengths or a uniform one. The sample time is
not in the files: the sweep sets it (dt = 1 ms and 2 ms). The teams were drawn,
not chosen: the same seed gives the same files, and no team was edited.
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


def team(kind: str, index: int, rng: np.random.Generator) -> dict:
    lo, hi = SIZES[kind]
    N = int(rng.integers(lo, hi + 1))
    edges = edges_of(kind, N, rng)
    leaders = sorted(int(x) for x in rng.choice(np.arange(1, N + 1), size=int(rng.integers(1, min(3, N) + 1)),
                                                 replace=False))
    agents = []
    for i in range(1, N + 1):
        l = float(np.round(rng.uniform(0.8, 1.2), 3))
        agents.append({"id": i, "offset": [float(x) for x in np.round(rng.uniform(-0.2, 0.3, 2), 3)],
                       "arm": {"m": float(np.round(rng.uniform(0.5, 2.0), 3)), "l": l, "lc": l / 2,
                               "I": float(np.round(rng.uniform(0.3, 0.9), 3))}})
    trial = {"kind": "mixture"} if rng.random() < 0.5 else {"kind": "uniform", "low": 6.0, "high": 12.0}
    return {"name": f"{kind}{index}-N{N}", "agents": agents,
            "edges": [[a, b, float(np.round(rng.uniform(0.5, 1.5), 3))] for a, b in edges],
            "leaders": leaders, "trial_length": trial, "iterations": 300}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    teams = [{"name": "paper", "iterations": 300}]
    teams += [team(kind, k, rng) for kind in KINDS for k in range(1, 5)]
    for n, data in enumerate(teams):
        exp = config.parse(data)  # refuses a bad team before writing anything
        path = args.out / f"{n:02d}-{exp.name}.toml"
        path.write_text(f"# team {n} of the suite (docs/learning/teams/generate.py --seed {args.seed})\n" + dumps(data))
        print(path, f"N = {len(exp.agents)}, leaders {exp.leaders}, {len(exp.edges)} edges")


if __name__ == "__main__":
    main()
