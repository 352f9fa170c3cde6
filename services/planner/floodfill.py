"""Micromouse flood fill: distances from the goal, then step to the lowest neighbour.

Every plan floods the known map (free-space assumption) outwards from the goal cells, giving
each cell its distance to the nearest goal, then walks down from the robot's cell: each step
goes to the neighbour with the lowest ``move cost + distance``; among equals it prefers going
straight on (the robot's last heading for the first step), then the order +x, +y, -x, -y.
Walking down a distance field gives a shortest path.
"""

from __future__ import annotations

from collections.abc import Mapping

from mazebot.common.grid import dijkstra_distances
from mazebot.common.messages import Cell

from .base import Planner

_EPS = 1e-9


class FloodFillPlanner(Planner):
    name = "floodfill"
    optimal = True

    def __init__(self, *, diagonal: bool = False) -> None:
        super().__init__(diagonal=diagonal)
        self._last_start: Cell | None = None
        self._heading: Cell | None = None

    def flood(self, goals: tuple[Cell, ...]) -> Mapping[Cell, float]:
        """Distance of every reachable cell to the nearest goal (moves are symmetric)."""
        assert self.grid is not None
        if not self.diagonal:
            return self.grid.distances(goals)
        return dijkstra_distances(goals, self.grid.moves, eps=_EPS)

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        last = self._last_start
        if last is not None and last != start and \
                max(abs(start[0] - last[0]), abs(start[1] - last[1])) == 1:
            self._heading = (start[0] - last[0], start[1] - last[1])
        self._last_start = start
        dist = self.flood(goals)
        if start not in dist:
            return None
        goal_set = set(goals)
        path = [start]
        heading = self._heading
        cur = start
        for _ in range(self.grid.width * self.grid.height):
            if cur in goal_set:
                return path
            best: tuple[float, int, Cell] | None = None
            for k, (n, step) in enumerate(self.grid.moves(cur)):
                if n not in dist:
                    continue
                straight = heading is not None and (n[0] - cur[0], n[1] - cur[1]) == heading
                key = (step + dist[n], 0 if straight else 1 + k, n)
                if best is None or key[0] < best[0] - _EPS or \
                        (abs(key[0] - best[0]) <= _EPS and key[1] < best[1]):
                    best = key
            if best is None:
                return None
            nxt = best[2]
            heading = (nxt[0] - cur[0], nxt[1] - cur[1])
            path.append(nxt)
            cur = nxt
        return None  # unreachable: a distance field has no cycles
