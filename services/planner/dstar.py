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
from collections.abc import Callable, Sequence

from mazebot.common.grid import Edge, heuristic
from mazebot.common.messages import Cell

from .base import Planner

INF = math.inf
Key = tuple[float, float]


class DStarLitePlanner(Planner):
    """D* Lite over the grid's flat cell indices (:meth:`Grid.steps`): ``g``, ``rhs`` and
    the open marks are lists by index, which is what a search repeated every move reads
    most."""

    name = "dstar"
    optimal = True

    def __init__(self, *, diagonal: bool = False) -> None:
        super().__init__(diagonal=diagonal)
        self.expansions = 0
        self._init_state((), None)

    def _init_state(self, goals: tuple[Cell, ...], start: Cell | None) -> None:
        n = 0 if self.grid is None else self.grid.width * self.grid.height
        self._cells: tuple[Cell, ...] = () if self.grid is None else self.grid.cells
        #: the grid's moves by flat index (bound once: the search asks for them most)
        self._steps: Callable[[int], tuple[tuple[int, float], ...]] = \
            _no_steps if self.grid is None else self.grid.steps
        self._goals = goals
        self._goal_set = set(goals)
        self._is_goal = [False] * n
        self.g: list[float] = [INF] * n
        self.rhs: list[float] = [INF] * n
        self._heap: list[tuple[float, float, int, int]] = []
        #: the counter of each index's live heap entry, 0 when it has none
        self._open = [0] * n
        self._counter = 0
        self.km = 0.0
        self._last: int | None = None
        self._pending: dict[int, None] = {}
        self._walk: list[Cell] = []  # the last path read, while nothing it read changed
        if start is None:
            return
        assert self.grid is not None
        s = self._last = self.grid.index(start)
        for goal in goals:
            i = self.grid.index(goal)
            self._is_goal[i] = True
            self.rhs[i] = 0.0
            self._push(i, s)

    # ----- Planner hooks ------------------------------------------------------------------
    def map_reset(self) -> None:
        self._init_state((), None)

    def walls_changed(self, edges: Sequence[Edge]) -> None:
        assert self.grid is not None
        self._walk = []
        for e in edges:
            for c in self.grid.edge_cells(e):
                self._pending[self.grid.index(c)] = None

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        if set(goals) != self._goal_set or self._last is None:
            self._init_state(goals, start)
        s = self.grid.index(start)
        if s != self._last:
            assert self._last is not None
            self.km += self._h(self._last, s)
            self._last = s
        if self._pending:
            pending, self._pending = self._pending, {}
            for c in pending:
                self._update_vertex(c, s)
        expanded = self.expansions
        self._compute(s)
        if self.expansions != expanded:  # g values changed (maybe): the walk may differ
            self._walk = []
        return self._extract(s)

    # ----- the algorithm (cells are flat indices) -----------------------------------------
    def _h(self, a: int, b: int) -> float:
        (ax, ay), (bx, by) = self._cells[a], self._cells[b]
        if not self.diagonal:  # heuristic()'s Manhattan distance, without the call
            return float(abs(ax - bx) + abs(ay - by))
        return heuristic((ax, ay), (bx, by), diagonal=True)

    def _key(self, s: int, start: int) -> Key:
        g, rhs = self.g[s], self.rhs[s]
        m = rhs if rhs < g else g
        return (m + self._h(start, s) + self.km, m)

    def _push(self, s: int, start: int) -> None:
        key = self._key(s, start)
        self._counter += 1
        self._open[s] = self._counter
        heapq.heappush(self._heap, (key[0], key[1], self._counter, s))

    def _top(self) -> tuple[Key, int] | None:
        heap, live = self._heap, self._open
        while heap:
            k1, k2, n, s = heap[0]
            if live[s] == n:
                return (k1, k2), s
            heapq.heappop(heap)
        return None

    def _update_vertex(self, u: int, start: int) -> None:
        g, rhs = self.g, self.rhs
        if not self._is_goal[u]:
            best = INF
            for n, step in self._steps(u):
                v = step + g[n]
                if v < best:
                    best = v
            rhs[u] = best
        self._open[u] = 0
        if g[u] != rhs[u]:
            self._push(u, start)

    def _compute(self, start: int) -> None:
        assert self.grid is not None
        g, rhs, heap, steps, update = self.g, self.rhs, self._heap, self._steps, \
            self._update_vertex
        limit = 50 * self.grid.width * self.grid.height + 1000  # every loop bounded
        for _ in range(limit):
            top = self._top()
            if top is None:
                return
            k_old, u = top
            start_key = self._key(start, start)
            if not (k_old < start_key or rhs[start] != g[start]):
                return
            k_new = self._key(u, start)
            heapq.heappop(heap)
            self._open[u] = 0
            self.expansions += 1
            if k_old < k_new:
                self._push(u, start)
            elif g[u] > rhs[u]:
                g[u] = rhs[u]
                for s, _ in steps(u):
                    update(s, start)
            else:
                g[u] = INF
                update(u, start)
                for s, _ in steps(u):
                    update(s, start)
        raise RuntimeError("D* Lite did not converge (bug): loop bound reached")

    def _extract(self, start: int) -> list[Cell] | None:
        """The walk down ``g`` from ``start``. Each step depends only on the cell it leaves
        (its moves and its neighbours' g), so from a cell of the last walk, with neither
        changed since, the walk is the rest of that one: the robot moved one cell along
        it and nothing new was sensed, as in more than half of a run's plans."""
        assert self.grid is not None
        g, is_goal, cells = self.g, self._is_goal, self.grid.cells
        if cells[start] in self._walk:
            return self._walk[self._walk.index(cells[start]):]
        if g[start] == INF and not is_goal[start]:
            return None
        path = [cells[start]]
        cur = start
        for _ in range(self.grid.width * self.grid.height):
            if is_goal[cur]:
                self._walk = list(path)
                return path
            best, best_n = INF, -1
            for n, step in self._steps(cur):
                v = step + g[n]
                if v < best - 1e-9:
                    best, best_n = v, n
            if best_n < 0:
                return None
            path.append(cells[best_n])
            cur = best_n
        return None


def _no_steps(i: int) -> tuple[tuple[int, float], ...]:
    """The moves of a planner that has no grid yet: none."""
    return ()
