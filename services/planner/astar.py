"""A* from the robot's cell to the nearest goal (:func:`common.grid.astar`).

Heuristic: Manhattan distance to the nearest goal (octile with diagonal moves), admissible and
consistent, so the first goal taken from the open list ends a shortest path. Ties on f are
broken deterministically: the larger g first, then the earlier insertion.
"""

from __future__ import annotations

from mazebot.common.grid import astar
from mazebot.common.messages import Cell

from .base import Planner


class AStarPlanner(Planner):
    name = "astar"
    optimal = True

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        return astar(start, goals, self.grid.moves, diagonal=self.diagonal)
