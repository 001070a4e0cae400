"""Experience: the certified lines of earlier answers in one world, reused by later queries.

The scene does not change under a planner (a new scene, or another set of fruits, is another
planner), so every line a planner returned stays certified free for as long as the planner
lives. Their waypoints are this roadmap's nodes and the lines its edges. A new query first tries
a route through it: the start and the goal each joined by a free line to one of their nearest
nodes (nearest first, in the joint-space metric), then the cheapest route between those nodes
(Dijkstra, each edge costing its metric length). A route is a path of certified lines like an
answer of Ariadne's Clew and is post-processed the same way; without one, the planner searches.
Like OMPL's Lightning/Thunder experience planners, but with lines that are proved, not sampled.

What a query is answered with then depends on the queries before it in the same world; a given
sequence of queries still gives the same answers.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable

import numpy as np

from daemon.core.plan.space import JointSpace


class Experience:
    def __init__(self, space: JointSpace, capacity: int = 512, connect_nearest: int = 3):
        self.space = space
        self.capacity = capacity
        self.connect_nearest = connect_nearest
        self.q = np.empty((capacity, space.dof))
        self.n = 0
        self.edges: list[dict[int, float]] = []

    def _node(self, q: np.ndarray) -> int | None:
        if self.n:
            same = np.nonzero(np.all(np.abs(self.q[: self.n] - q) <= 1e-12, axis=1))[0]
            if same.size:
                return int(same[0])
        if self.n == self.capacity:
            return None
        self.q[self.n] = q
        self.edges.append({})
        self.n += 1
        return self.n - 1

    def add_path(self, path_rad: np.ndarray) -> None:
        """Every line of a certified path joins the roadmap (once full, nothing more is added)."""
        prev = None
        for q in np.atleast_2d(np.asarray(path_rad, dtype=float)):
            k = self._node(q)
            if k is not None and prev is not None and k != prev:
                cost = float(self.space.distance(self.q[prev], self.q[k]))
                self.edges[prev][k] = self.edges[k][prev] = cost
            prev = k

    def _joined(
        self, q: np.ndarray, is_free: Callable[[np.ndarray, np.ndarray], bool], to_node: bool
    ) -> dict[int, float]:
        """Up to connect_nearest of the nearest nodes reachable by a free line from q (to q)."""
        d = self.space.distance(q, self.q[: self.n])
        out = {}
        for k in np.argsort(d, kind="stable"):
            if len(out) == self.connect_nearest:
                break
            free = is_free(self.q[k], q) if to_node else is_free(q, self.q[k])
            if free:
                out[int(k)] = float(d[k])
        return out

    def route(
        self, start: np.ndarray, goal: np.ndarray, is_free: Callable[[np.ndarray, np.ndarray], bool]
    ) -> np.ndarray | None:
        """A path start -> roadmap nodes -> goal of certified lines, or None."""
        if self.n == 0:
            return None
        entry = self._joined(start, is_free, to_node=False)
        if not entry:
            return None
        exits = self._joined(goal, is_free, to_node=True)
        if not exits:
            return None
        # Dijkstra from the start (parent -1) over the nodes, closed by the cheapest exit to the goal.
        best = dict(entry)
        parent = {k: -1 for k in entry}
        heap = [(c, k) for k, c in entry.items()]
        heapq.heapify(heap)
        done: set[int] = set()
        finish, finish_cost = None, np.inf
        while heap:
            cost, k = heapq.heappop(heap)
            if k in done or cost > best.get(k, np.inf):
                continue
            done.add(k)
            if cost >= finish_cost:
                break
            if k in exits and cost + exits[k] < finish_cost:
                finish, finish_cost = k, cost + exits[k]
            for j, c in self.edges[k].items():
                if cost + c < best.get(j, np.inf):
                    best[j], parent[j] = cost + c, k
                    heapq.heappush(heap, (cost + c, j))
        if finish is None:
            return None
        chain = []
        k = finish
        while k != -1:
            chain.append(self.q[k])
            k = parent[k]
        return np.stack([start, *chain[::-1], goal])
