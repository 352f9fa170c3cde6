"""D* Lite (Koenig & Likhachev, 2002): an incremental search that repairs itself.

The search runs backwards, rooted at the goals (``rhs = 0`` at every goal cell, which handles a
goal *set*), towards the robot's cell, with the usual two-part keys
``[min(g, rhs) + h(start, s) + km, min(g, rhs)]``. When walls change, only the cells whose
outgoing moves changed are updated (:meth:`DStarLitePlanner.walls_changed`) and the search
resumes from its previous state; when the robot moves, ``km`` grows by the heuristic distance
moved instead of re-keying the queue. The plan is read by walking from the robot's cell to the
neighbour minimising ``move cost + g`` (ties in the move order +x, +y, -x, -y, diagonals).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

from mazebot.common.grid import Edge, heuristic
from mazebot.common.messages import Cell

from .base import Planner

INF = math.inf
Key = tuple[float, float]


class DStarLitePlanner(Planner):
    name = "dstar"
    optimal = True

    def __init__(self, *, diagonal: bool = False) -> None:
        super().__init__(diagonal=diagonal)
        self.expansions = 0
        self._init_state((), None)

    def _init_state(self, goals: tuple[Cell, ...], start: Cell | None) -> None:
        self._goals = goals
        self._goal_set = set(goals)
        self.g: dict[Cell, float] = {}
        self.rhs: dict[Cell, float] = {}
        self._heap: list[tuple[float, float, int, Cell]] = []
        self._open: dict[Cell, int] = {}
        self._counter = 0
        self.km = 0.0
        self._last: Cell | None = start
        self._pending: dict[Cell, None] = {}
        for goal in goals:
            self.rhs[goal] = 0.0
            assert start is not None
            self._push(goal, start)

    # ----- Planner hooks ------------------------------------------------------------------
    def map_reset(self) -> None:
        self._init_state((), None)

    def walls_changed(self, edges: Sequence[Edge]) -> None:
        assert self.grid is not None
        for e in edges:
            for c in self.grid.edge_cells(e):
                self._pending[c] = None

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        if set(goals) != self._goal_set or self._last is None:
            self._init_state(goals, start)
        if start != self._last:
            assert self._last is not None
            self.km += self._h(self._last, start)
            self._last = start
        if self._pending:
            pending, self._pending = self._pending, {}
            for c in pending:
                self._update_vertex(c, start)
        self._compute(start)
        return self._extract(start)

    # ----- the algorithm ------------------------------------------------------------------
    def _h(self, a: Cell, b: Cell) -> float:
        return heuristic(a, b, diagonal=self.diagonal)

    def _key(self, s: Cell, start: Cell) -> Key:
        m = min(self.g.get(s, INF), self.rhs.get(s, INF))
        return (m + self._h(start, s) + self.km, m)

    def _push(self, s: Cell, start: Cell) -> None:
        key = self._key(s, start)
        self._counter += 1
        self._open[s] = self._counter
        heapq.heappush(self._heap, (key[0], key[1], self._counter, s))

    def _top(self) -> tuple[Key, Cell] | None:
        heap, live = self._heap, self._open
        while heap:
            k1, k2, n, s = heap[0]
            if live.get(s) == n:
                return (k1, k2), s
            heapq.heappop(heap)
        return None

    def _update_vertex(self, u: Cell, start: Cell) -> None:
        assert self.grid is not None
        if u not in self._goal_set:
            g = self.g
            best = INF
            for n, step in self.grid.moves(u):
                v = step + g.get(n, INF)
                if v < best:
                    best = v
            self.rhs[u] = best
        self._open.pop(u, None)
        if self.g.get(u, INF) != self.rhs.get(u, INF):
            self._push(u, start)

    def _compute(self, start: Cell) -> None:
        assert self.grid is not None
        grid, g, rhs = self.grid, self.g, self.rhs
        limit = 50 * grid.width * grid.height + 1000  # every loop bounded
        for _ in range(limit):
            top = self._top()
            if top is None:
                return
            k_old, u = top
            start_key = self._key(start, start)
            if not (k_old < start_key or rhs.get(start, INF) != g.get(start, INF)):
                return
            k_new = self._key(u, start)
            heapq.heappop(self._heap)
            del self._open[u]
            self.expansions += 1
            if k_old < k_new:
                self._push(u, start)
            elif g.get(u, INF) > rhs.get(u, INF):
                g[u] = rhs[u]
                for s, _ in grid.moves(u):
                    self._update_vertex(s, start)
            else:
                g[u] = INF
                self._update_vertex(u, start)
                for s, _ in grid.moves(u):
                    self._update_vertex(s, start)
        raise RuntimeError("D* Lite did not converge (bug): loop bound reached")

    def _extract(self, start: Cell) -> list[Cell] | None:
        assert self.grid is not None
        g = self.g
        if g.get(start, INF) == INF and start not in self._goal_set:
            return None
        path = [start]
        cur = start
        for _ in range(self.grid.width * self.grid.height):
            if cur in self._goal_set:
                return path
            best, best_n = INF, None
            for n, step in self.grid.moves(cur):
                v = step + g.get(n, INF)
                if v < best - 1e-9:
                    best, best_n = v, n
            if best_n is None:
                return None
            path.append(best_n)
            cur = best_n
        return None
