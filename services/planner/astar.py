"""A* from the robot's cell to the nearest goal (:func:`common.grid.astar`).

Heuristic: Manhattan distance to the nearest goal (octile with diagonal moves), admissible and
consistent, so the first goal taken from the open list ends a shortest path. Ties on f are
broken deterministically: the larger g first, then the earlier insertion.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Collection

from mazebot.common.grid import Grid, heuristic
from mazebot.common.messages import Cell

from .base import Planner


class AStarPlanner(Planner):
    name = "astar"
    optimal = True

    def __init__(self, *, diagonal: bool = False) -> None:
        super().__init__(diagonal=diagonal)
        self._estimates: list[float] = []
        self._estimated_for: tuple[tuple[Cell, ...], int, int] | None = None

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        # The heuristic depends on the goals and the map's size only: kept while they stay
        # (a whole phase of a competition run, often).
        width, height = self.grid.width, self.grid.height
        if self._estimated_for != (goals, width, height):
            self._estimates = [-1.0] * (width * height)
            self._estimated_for = (goals, width, height)
        return grid_astar(self.grid, start, goals, estimates=self._estimates)


def grid_astar(grid: Grid, start: Cell, goals: Collection[Cell], *,
               estimates: list[float] | None = None) -> list[Cell] | None:
    """:func:`common.grid.astar` over ``grid``'s moves, push for push (so the same path), on
    flat cell indices: the moves come from the grid's per-cell cache (:meth:`Grid.steps`),
    and costs and parents are lists. ``estimates``, by flat index, holds the heuristic of
    the cells already estimated towards these same goals (-1 for the others); the search
    fills it in, so a caller planning to the same goals again can hand it back."""
    cells, n = grid.cells, grid.width * grid.height
    s = grid.index(start)
    goal_set = {grid.index(g) for g in goals}
    goal_cells = [cells[g] for g in goal_set]
    known = [-1.0] * n if estimates is None else estimates

    def h(i: int) -> float:
        est = known[i]
        if est < 0:
            # the minimum over the goals is the same float in any order
            if grid.diagonal:
                est = min(heuristic(cells[i], g, diagonal=True) for g in goal_cells)
            else:  # heuristic()'s Manhattan distance, without a call per goal
                x, y = cells[i]
                est = float(min(abs(x - gx) + abs(y - gy) for gx, gy in goal_cells))
            known[i] = est
        return est

    g_cost = [math.inf] * n
    g_cost[s] = 0.0
    parent = [-1] * n
    closed = [False] * n
    counter = 0
    heap: list[tuple[float, float, int, int]] = [(h(s), -0.0, 0, s)]
    while heap:
        _, neg_g, _, cur = heapq.heappop(heap)
        if closed[cur]:
            continue
        if cur in goal_set:
            path = [cur]
            while path[-1] != s:
                path.append(parent[path[-1]])
            return [cells[i] for i in reversed(path)]
        closed[cur] = True
        cur_g = -neg_g
        for m, move_cost in grid.steps(cur):
            if closed[m]:
                continue
            new = cur_g + move_cost
            if new < g_cost[m]:
                g_cost[m] = new
                parent[m] = cur
                counter += 1
                est = known[m]
                heapq.heappush(heap, (new + (est if est >= 0 else h(m)), -new, counter, m))
    return None
