"""The seed's planner, exactly: breadth-first search with a FIFO queue.

The rules are in docs/seed.md#free-space-planner (take a cell from the queue, stop if it is
the goal, queue each neighbour reached more cheaply): the start gets cost 0 and is queued; a
cell is taken from the front of the queue and tested against the goals (the goal test happens
when a cell is *taken*, not when it is queued); each neighbour, in the order +x, +y, -x, -y
(the seed's north, west, south, east in its own frame, which is why its tentative paths run
along x first), is queued whenever a strictly cheaper cost to it is found, with the current
cell as its parent. With diagonal moves the four diagonal neighbours follow, at cost sqrt(2)
(a float: the seed's ``int`` truncated its 0.707; docs/seed.md#diagonal-extension). The
queue running empty is the seed's "no path" (docs/seed.md#replanning-and-end-conditions).

The search is :func:`common.grid.fifo_search`, the same one the maze model and the explorer
use for "the shortest path found", so all of them agree on which of equal paths it is.
"""

from __future__ import annotations

from mazebot.common.grid import fifo_search
from mazebot.common.messages import Cell

from .base import Planner


class SeedPlanner(Planner):
    name = "seed"
    optimal = True  # for 4-moves: BFS with unit costs; with diagonals it is not guaranteed

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        assert self.grid is not None
        return fifo_search(start, goals, self.grid.moves)
