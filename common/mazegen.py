"""Seeded random mazes: perfect mazes (depth-first carve) and braided mazes (with loops).

A depth-first carve alone gives long corridors with a single route, where a free-space planner
barely replans; braiding removes a fraction of the dead ends, which opens loops and gives the
planners real choices.
"""

from __future__ import annotations

import numpy as np

from .grid import DIRECTION_ORDER, step
from .maze import Maze
from .messages import OPEN, WALL, Cell


def generate(width: int, height: int, *, seed: int, braid: float = 0.0,
             start: Cell = (0, 0), goals: tuple[Cell, ...] | None = None,
             cell_size_m: float = 1.0) -> Maze:
    """A random maze reproducible from ``seed``.

    ``braid`` in [0, 1] is the fraction of dead ends removed (0: a perfect maze, every pair of
    cells joined by exactly one path; 1: no dead ends). Goals default to the centre cells.
    """
    if width < 1 or height < 1:
        raise ValueError(f"maze size must be at least 1x1, got {width}x{height}")
    if not 0.0 <= braid <= 1.0:
        raise ValueError(f"braid must be in [0, 1], got {braid}")
    rng = np.random.default_rng(seed)
    maze = Maze.empty(width, height, fill=WALL, start=start, goals=goals,
                      cell_size_m=cell_size_m, name=f"gen-{width}x{height}-s{seed}-b{braid:g}")
    _carve(maze, rng)
    if braid > 0:
        _braid(maze, rng, braid)
    return maze


def _carve(maze: Maze, rng: np.random.Generator) -> None:
    """Iterative recursive-backtracker from a random cell."""
    w, h = maze.width, maze.height
    visited = np.zeros((w, h), dtype=bool)
    first = (int(rng.integers(w)), int(rng.integers(h)))
    visited[first] = True
    stack = [first]
    while stack:
        c = stack[-1]
        options = [d for d in DIRECTION_ORDER
                   if maze.in_bounds(n := step(c, d)) and not visited[n]]
        if not options:
            stack.pop()
            continue
        d = options[int(rng.integers(len(options)))]
        n = step(c, d)
        maze.set_wall(c, d, OPEN)
        visited[n] = True
        stack.append(n)


def _open_sides(maze: Maze, c: Cell) -> int:
    return sum(1 for d in DIRECTION_ORDER if maze.wall(c, d) == OPEN)


def _braid(maze: Maze, rng: np.random.Generator, fraction: float) -> None:
    dead_ends = [c for c in maze.cells() if _open_sides(maze, c) == 1]
    order = rng.permutation(len(dead_ends))
    for k in order:
        c = dead_ends[int(k)]
        if _open_sides(maze, c) != 1 or rng.random() >= fraction:
            continue
        walls = [d for d in DIRECTION_ORDER if maze.wall(c, d) == WALL
                 and maze.in_bounds(step(c, d))]
        if not walls:
            continue
        # Prefer joining another dead end: removes two at once, as braiding usually does.
        best = [d for d in walls if _open_sides(maze, step(c, d)) == 1] or walls
        d = best[int(rng.integers(len(best)))]
        maze.set_wall(c, d, OPEN)
