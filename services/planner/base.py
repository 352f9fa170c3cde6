"""The planner interface: a search over the grid graph of the known wall map.

The graph (:class:`common.grid.Grid`) is the tri-state wall map under the **free-space
assumption**: a 4-move is allowed unless the edge between the cells is a known wall (unknown
counts as open); a diagonal move (optional) only when the four edges meeting at the corner it
passes are known open (the seed's rule, docs/seed.md#diagonal-extension: the robot moves
diagonally only through space it has already seen). A 4-move costs 1, a diagonal sqrt(2) (the
seed truncated 0.707 into an int; we do not). Cells are ``(x, y)``; x east, y north
(REP-103), as in :mod:`common.maze`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import ClassVar

import numpy as np

from mazebot.common.grid import Edge, Grid
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell


def changed_edges(old_h: np.ndarray, old_v: np.ndarray, new_h: np.ndarray,
                  new_v: np.ndarray) -> list[Edge]:
    """Edges whose state differs between two maps of the same size, the ``h`` ones first,
    each kind row by row. (Flat positions and divmod: a planner diffs the map every plan, and
    ``np.argwhere`` costs several times more on maps this small.)"""
    out: list[Edge] = []
    for kind, old, new in (("h", old_h, new_h), ("v", old_v, new_v)):
        if old.tobytes() == new.tobytes():  # the common case, and cheaper to rule out
            continue
        width = old.shape[1]
        out += [(kind, k // width, k % width) for k in np.flatnonzero(old != new).tolist()]
    return out


class Planner:
    """A planner over the known wall map.

    :meth:`plan` diffs the map against the one it saw last, tells :meth:`walls_changed` which
    edges changed (incremental planners repair their search there) and searches from
    ``start`` to the nearest of ``goals``. Returns the cells from ``start`` to a goal (both
    included), or None when no goal is reachable. Subclasses implement :meth:`search`.
    """

    name: ClassVar[str] = "base"
    #: Whether every plan is a shortest path under the free-space assumption.
    optimal: ClassVar[bool] = False

    def __init__(self, *, diagonal: bool = False) -> None:
        self.diagonal = diagonal
        self.grid: Grid | None = None
        self._seen_h: np.ndarray | None = None
        self._seen_v: np.ndarray | None = None
        self.searches = 0

    def reset(self) -> None:
        """Forget everything (next plan searches from scratch)."""
        self.grid = None
        self._seen_h = self._seen_v = None

    def plan(self, known: Maze, start: Cell, goals: Iterable[Cell]) -> list[Cell] | None:
        goal_set: tuple[Cell, ...] = tuple(dict.fromkeys((int(g[0]), int(g[1])) for g in goals))
        start = (int(start[0]), int(start[1]))
        if not goal_set:
            raise ValueError("plan needs at least one goal cell")
        for c in (start, *goal_set):
            if not known.in_bounds(c):
                raise ValueError(f"cell {c} is outside the {known.width}x{known.height} map")
        if self.grid is None or self._seen_h is None or self._seen_v is None or \
                (self.grid.width, self.grid.height) != (known.width, known.height):
            self.grid = Grid.from_maze(known, diagonal=self.diagonal)
            self._seen_h, self._seen_v = known.h.copy(), known.v.copy()
            self.map_reset()
        else:
            edges = changed_edges(self._seen_h, self._seen_v, known.h, known.v)
            if edges:
                for e in edges:
                    self.grid.set_edge(e, known.edge(e))
                self._seen_h[...] = known.h
                self._seen_v[...] = known.v
                self.walls_changed(edges)
        self.searches += 1
        return self.search(start, goal_set)

    # ----- hooks ----------------------------------------------------------------------------
    def map_reset(self) -> None:
        """Called when the grid was (re)built from a whole map: drop incremental state."""

    def walls_changed(self, edges: Sequence[Edge]) -> None:
        """Called with the edges whose state changed since the last plan (``self.grid``
        already holds the new states)."""

    def search(self, start: Cell, goals: tuple[Cell, ...]) -> list[Cell] | None:
        raise NotImplementedError


def path_problems(known: Maze, path: Sequence[Cell], start: Cell, goals: Iterable[Cell], *,
                  diagonal: bool = False) -> list[str]:
    """What is wrong with a plan (empty when nothing): it must start at ``start``, end in a
    goal, and every step must be an allowed move in ``known``."""
    problems: list[str] = []
    if not path:
        return ["empty path"]
    if tuple(path[0]) != tuple(start):
        problems.append(f"starts at {path[0]}, not at {start}")
    if tuple(path[-1]) not in {tuple(g) for g in goals}:
        problems.append(f"ends at {path[-1]}, not in a goal")
    grid = Grid.from_maze(known, diagonal=diagonal)
    for a, b in zip(path, path[1:], strict=False):
        if math.isinf(grid.cost(tuple(a), tuple(b))):  # type: ignore[arg-type]
            problems.append(f"step {a} -> {b} is not an allowed move")
    return problems
