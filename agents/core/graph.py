"""The team's communication graph (ALGORITHM.md section 1).

Undirected follower graph with weights a_ij = a_ji > 0, leaders l_i = 1, and
``Omega = L + L_d`` (Laplacian plus leader diagonal), symmetric positive definite
exactly when every connected component holds a leader (paper's Remark 1).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import GraphError


@dataclass(frozen=True)
class Graph:
    """A validated graph; build it with :func:`make_graph`."""

    ids: tuple[int, ...]  # agent ids, sorted
    weights: dict[tuple[int, int], float]  # a_ij for i < j
    leaders: frozenset[int]  # agents with l_i = 1

    def neighbours(self, i: int) -> list[tuple[int, float]]:
        """(j, a_ij) for every neighbour j of i, sorted by j."""
        out = []
        for (a, b), w in self.weights.items():
            if a == i:
                out.append((b, w))
            elif b == i:
                out.append((a, w))
        return sorted(out)

    def hops(self) -> dict[int, int]:
        """Each agent's distance in edges to its nearest leader (0 for a leader)."""
        dist = {i: 0 for i in self.leaders}
        todo = sorted(self.leaders)
        while todo:
            nxt = []
            for i in todo:
                for j, _ in self.neighbours(i):
                    if j not in dist:
                        dist[j] = dist[i] + 1
                        nxt.append(j)
            todo = nxt
        return dist

    def omega(self) -> np.ndarray:
        """Omega = L + L_d, (N, N), rows and columns in the order of ``ids``."""
        index = {i: k for k, i in enumerate(self.ids)}
        om = np.zeros((len(self.ids), len(self.ids)))
        for (a, b), w in self.weights.items():
            ia, ib = index[a], index[b]
            om[ia, ib] -= w
            om[ib, ia] -= w
            om[ia, ia] += w
            om[ib, ib] += w
        for i in self.leaders:
            om[index[i], index[i]] += 1.0
        return om

    def components(self) -> list[list[int]]:
        """Connected components, each sorted, in order of their smallest id."""
        seen: set[int] = set()
        comps = []
        for start in self.ids:
            if start in seen:
                continue
            comp, todo = [], [start]
            seen.add(start)
            while todo:
                i = todo.pop()
                comp.append(i)
                for j, _ in self.neighbours(i):
                    if j not in seen:
                        seen.add(j)
                        todo.append(j)
            comps.append(sorted(comp))
        return comps


def make_graph(
    ids: Sequence[int],
    edges: Iterable[tuple[int, int, float]],
    leaders: Iterable[int],
) -> Graph:
    """Validate and build a graph. Raises :class:`GraphError` naming what is wrong."""
    ids_sorted = tuple(sorted(ids))
    if not ids_sorted:
        raise GraphError("agents: the team is empty; give at least one agent")
    if len(set(ids_sorted)) != len(ids_sorted):
        dup = sorted({i for i in ids_sorted if ids_sorted.count(i) > 1})
        raise GraphError(f"agents: id {dup[0]} is given twice; give every agent its own id")
    if ids_sorted[0] < 1:
        raise GraphError(f"agents: id {ids_sorted[0]} is not allowed; ids count from 1")
    known = set(ids_sorted)
    weights: dict[tuple[int, int], float] = {}
    for i, j, w in edges:
        for end in (i, j):
            if end not in known:
                raise GraphError(
                    f"edges: edge ({i}, {j}) names agent {end}, which is not in agents "
                    f"(ids {list(ids_sorted)}); add the agent or remove the edge"
                )
        if i == j:
            raise GraphError(f"edges: edge ({i}, {j}) is a self-loop; an edge joins two agents")
        if not w > 0:
            raise GraphError(f"edges: edge ({i}, {j}) has weight {w}; weights must be > 0")
        key = (min(i, j), max(i, j))
        if key in weights:
            raise GraphError(f"edges: edge ({i}, {j}) is given twice; give each edge once")
        weights[key] = float(w)
    lead = frozenset(leaders)
    for i in sorted(lead):
        if i not in known:
            raise GraphError(f"leaders: agent {i} is not in agents (ids {list(ids_sorted)})")
    graph = Graph(ids=ids_sorted, weights=weights, leaders=lead)
    for comp in graph.components():
        if not lead.intersection(comp):
            raise GraphError(
                f"leaders: the connected component {comp} has no leader, so it can never "
                "learn the reference; add one of its agents to leaders or connect it "
                "to a component that has one"
            )
    return graph
