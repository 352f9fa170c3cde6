"""The planner interface and the grid graph every planner searches.

The graph is the tri-state wall map under the **free-space assumption**: a 4-move between
neighbouring cells is allowed unless the edge between them is a known wall (unknown counts as
open); a diagonal move (optional) is allowed only when every wall involved is known open, that
is the four edges meeting at the corner the move passes (the report's rule: the robot moves
diagonally only through space it has already seen). Out-of-bounds is never passable. A
4-move costs 1, a diagonal sqrt(2) (the report truncated 0.707 into an int; we do not).

Cells are ``(x, y)``; x east, y north (REP-103), as in :mod:`common.maze`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import ClassVar

import numpy as np
from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, WALL, Cell

#: An edge of the wall map: ("h", j, i) south edge of cell (i, j), ("v", j, i) west edge.
Edge = tuple[str, int, int]

SQRT2 = math.sqrt(2.0)
#: 4-moves in the seed's expansion order +x, +y, -x, -y.
STEPS4: tuple[Cell, ...] = ((1, 0), (0, 1), (-1, 0), (0, -1))
#: Diagonal moves, counter-clockwise from +x+y (after the four straight moves).
STEPS_DIAG: tuple[Cell, ...] = ((1, 1), (-1, 1), (-1, -1), (1, -1))


class Grid:
    """Edge states as nested Python lists (fast scalar access) plus the move rules."""

    def __init__(self, width: int, height: int, *, diagonal: bool = False) -> None:
        self.width = width
        self.height = height
        self.diagonal = diagonal
        self.h: list[list[int]] = [[WALL] * width for _ in range(height + 1)]
        self.v: list[list[int]] = [[WALL] * (width + 1) for _ in range(height)]

    @classmethod
    def from_maze(cls, known: Maze, *, diagonal: bool = False) -> Grid:
        g = cls(known.width, known.height, diagonal=diagonal)
        g.h = known.h.tolist()
        g.v = known.v.tolist()
        return g

    def in_bounds(self, c: Cell) -> bool:
        return 0 <= c[0] < self.width and 0 <= c[1] < self.height

    def corner_open(self, cx: int, cy: int) -> bool:
        """True when the four edges meeting at post (cx, cy) are all known open."""
        h, v = self.h, self.v
        return (h[cy][cx - 1] == OPEN and h[cy][cx] == OPEN
                and v[cy - 1][cx] == OPEN and v[cy][cx] == OPEN)

    def moves(self, c: Cell) -> list[tuple[Cell, float]]:
        """Allowed moves from ``c`` with their costs: +x, +y, -x, -y, then the diagonals
        +x+y, -x+y, -x-y, +x-y."""
        x, y = c
        h, v = self.h, self.v
        out: list[tuple[Cell, float]] = []
        if x + 1 < self.width and v[y][x + 1] != WALL:
            out.append(((x + 1, y), 1.0))
        if y + 1 < self.height and h[y + 1][x] != WALL:
            out.append(((x, y + 1), 1.0))
        if x > 0 and v[y][x] != WALL:
            out.append(((x - 1, y), 1.0))
        if y > 0 and h[y][x] != WALL:
            out.append(((x, y - 1), 1.0))
        if self.diagonal:
            for dx, dy in STEPS_DIAG:
                nx, ny = x + dx, y + dy
                if 0 <= nx < self.width and 0 <= ny < self.height and \
                        self.corner_open(x + (dx > 0), y + (dy > 0)):
                    out.append(((nx, ny), SQRT2))
        return out

    def cost(self, a: Cell, b: Cell) -> float:
        """Cost of the single move a -> b, ``inf`` when it is not allowed."""
        for n, c in self.moves(a):
            if n == b:
                return c
        return math.inf

    def set_edge(self, e: Edge, state: int) -> None:
        grid, j, i = e
        (self.h if grid == "h" else self.v)[j][i] = state

    def edge_cells(self, e: Edge) -> list[Cell]:
        """Cells whose outgoing move costs change when edge ``e`` changes: the two cells it
        separates and, with diagonals, the cells around both of its end posts."""
        grid, j, i = e
        if grid == "h":
            cells = [(i, j - 1), (i, j)]
            posts = [(i, j), (i + 1, j)]
        else:
            cells = [(i - 1, j), (i, j)]
            posts = [(i, j), (i, j + 1)]
        if self.diagonal:
            for px, py in posts:
                cells += [(px - 1, py - 1), (px, py - 1), (px - 1, py), (px, py)]
        seen: dict[Cell, None] = {}
        for c in cells:
            if self.in_bounds(c):
                seen.setdefault(c, None)
        return list(seen)


def heuristic(a: Cell, b: Cell, *, diagonal: bool) -> float:
    """Manhattan distance (octile with diagonal moves): admissible and consistent."""
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    if not diagonal:
        return float(dx + dy)
    return float(max(dx, dy) - min(dx, dy)) + SQRT2 * min(dx, dy)


def path_cost(path: Sequence[Cell]) -> float:
    """Length of a path in cell units (1 per straight move, sqrt(2) per diagonal)."""
    return sum(1.0 if abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 else SQRT2
               for a, b in zip(path, path[1:], strict=False))


def changed_edges(old_h: np.ndarray, old_v: np.ndarray, new_h: np.ndarray,
                  new_v: np.ndarray) -> list[Edge]:
    """Edges whose state differs between two maps of the same size."""
    out: list[Edge] = [("h", int(j), int(i)) for j, i in np.argwhere(old_h != new_h)]
    out += [("v", int(j), int(i)) for j, i in np.argwhere(old_v != new_v)]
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
                    self.grid.set_edge(e, int((known.h if e[0] == "h" else known.v)[e[1], e[2]]))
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
