"""A* from the robot's cell to the nearest goal.

Heuristic: Manhattan distance to the nearest goal (octile with diagonal moves), admissible and
consistent, so the first goal taken from the open list ends a shortest path. Ties on f are
broken deterministically: the larger g first (the deeper node, which keeps A* on one of the
many equal paths instead of widening over all of them), then the earlier insertion.
"""

from __future__ import annotations

import heapq
import math

from mazebot.common.messages import Cell

from .base import Planner, heuristic


class AStarPlanner(Planner):
    name = "astar"
    optimal = True

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        grid = self.grid
        goal_set = set(goals)
        diag = self.diagonal

        def h(c: Cell) -> float:
            return min(heuristic(c, g, diagonal=diag) for g in goals)

        g_cost: dict[Cell, float] = {start: 0.0}
        parent: dict[Cell, Cell] = {}
        closed: set[Cell] = set()
        counter = 0
        heap: list[tuple[float, float, int, Cell]] = [(h(start), -0.0, 0, start)]
        while heap:
            _, neg_g, _, cur = heapq.heappop(heap)
            if cur in closed:
                continue
            if cur in goal_set:
                path = [cur]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return path[::-1]
            closed.add(cur)
            cur_g = -neg_g
            for n, step in grid.moves(cur):
                if n in closed:
                    continue
                new = cur_g + step
                if new < g_cost.get(n, math.inf):
                    g_cost[n] = new
                    parent[n] = cur
                    counter += 1
                    heapq.heappush(heap, (new + h(n), -new, counter, n))
        return None
