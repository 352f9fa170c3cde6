"""The maze model: size, tri-state edge walls, start and goal cells, cell size.

x grows east, y north, (0, 0) is the south-west cell. Each edge is stored once:
``h[j, i]`` is the horizontal edge on the south side of cell (i, j) (j in 0..height),
``v[j, i]`` the vertical edge on the west side of cell (i, j) (i in 0..width).
Values are -1 unknown, 0 open, 1 wall (:data:`common.messages.UNKNOWN` ...).

Directions, edge indexing and the searches live in :mod:`common.grid` (re-exported here for
the model's users); maze files are :mod:`common.mazeio`, which builds on this module and is
never imported by it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import grid
from .grid import DIRECTION_ORDER, DIRECTIONS, OPPOSITE, Edge, edge_index
from .messages import OPEN, UNKNOWN, WALL, Cell, MazeInfo, WallMap


@dataclass
class Maze:
    """A maze or a partial map of one (tri-state edges)."""

    width: int
    height: int
    h: np.ndarray  # int8, shape (height + 1, width)
    v: np.ndarray  # int8, shape (height, width + 1)
    start: Cell = (0, 0)
    goals: tuple[Cell, ...] = ()
    cell_size_m: float = 1.0
    name: str = ""
    source: str = field(default="", compare=False)

    # ----- construction -------------------------------------------------------------
    @classmethod
    def empty(cls, width: int, height: int, *, fill: int = UNKNOWN, boundary: int | None = None,
              start: Cell = (0, 0), goals: Sequence[Cell] | None = None,
              cell_size_m: float = 1.0, name: str = "") -> Maze:
        """A maze whose interior edges all hold ``fill``; boundary edges hold ``boundary``
        (default: the same as ``fill``)."""
        h = np.full((height + 1, width), fill, dtype=np.int8)
        v = np.full((height, width + 1), fill, dtype=np.int8)
        if boundary is not None:
            h[0, :] = h[height, :] = boundary
            v[:, 0] = v[:, width] = boundary
        g = tuple(goals) if goals is not None else default_goals(width, height)
        return cls(width, height, h, v, start=start, goals=g, cell_size_m=cell_size_m, name=name)

    def unknown_copy(self) -> Maze:
        """A map of the same size, start and goals with every edge unknown."""
        return Maze.empty(self.width, self.height, start=self.start, goals=self.goals,
                          cell_size_m=self.cell_size_m, name=self.name)

    def copy(self) -> Maze:
        return Maze(self.width, self.height, self.h.copy(), self.v.copy(), start=self.start,
                    goals=self.goals, cell_size_m=self.cell_size_m, name=self.name,
                    source=self.source)

    # ----- queries ------------------------------------------------------------------
    def in_bounds(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.width and 0 <= cell[1] < self.height

    def cells(self) -> Iterator[Cell]:
        for y in range(self.height):
            for x in range(self.width):
                yield (x, y)

    def edge(self, e: Edge) -> int:
        """State of one edge, ``("h", j, i)`` or ``("v", j, i)``."""
        kind, j, i = e
        # item() reads a Python int straight away: the explorer reads edges per sensed cell
        state: int = (self.h if kind == "h" else self.v).item(j, i)
        return state

    def set_edge(self, e: Edge, state: int) -> bool:
        """Set one edge; returns True when its state changed."""
        kind, j, i = e
        arr = self.h if kind == "h" else self.v
        if arr.item(j, i) == state:
            return False
        arr[j, i] = state
        return True

    def wall(self, cell: Cell, direction: str) -> int:
        """State of the edge on ``direction`` side of ``cell``."""
        return self.edge(edge_index(cell, direction))

    def set_wall(self, cell: Cell, direction: str, state: int) -> bool:
        """Set one edge; returns True when its state changed."""
        return self.set_edge(edge_index(cell, direction), state)

    def copy_walls_from(self, other: Maze, cell: Cell) -> int:
        """Copy the four walls of ``cell`` from ``other`` (a map of the same size: the true
        maze, say, into what the robot knows); returns how many of them changed. One call
        instead of four reads and four writes: the explorer senses a few cells per move."""
        x, y = cell
        changed = 0
        for mine, theirs, j, i in ((self.v, other.v, y, x + 1), (self.h, other.h, y + 1, x),
                                   (self.v, other.v, y, x), (self.h, other.h, y, x)):
            state = theirs.item(j, i)
            if mine.item(j, i) != state:
                mine[j, i] = state
                changed += 1
        return changed

    def cell_walls(self, cell: Cell) -> dict[str, int]:
        return {d: self.wall(cell, d) for d in DIRECTION_ORDER}

    def passable(self, cell: Cell, direction: str, *, unknown_open: bool = True) -> bool:
        """True when the robot may move from ``cell`` one step in ``direction``: the
        neighbour is inside the maze and the edge is open (or unknown, when treated open)."""
        if not self.in_bounds(grid.step(cell, direction)):
            return False
        w = self.wall(cell, direction)
        return w == OPEN or (unknown_open and w == UNKNOWN)

    def neighbors(self, cell: Cell, *, unknown_open: bool = True) -> Iterator[Cell]:
        """4-neighbours reachable from ``cell``, in the seed's order +x, +y, -x, -y."""
        return grid.neighbours(cell, lambda c, d: self.passable(c, d, unknown_open=unknown_open))

    def shortest_path(self, start: Cell | None = None, goals: Iterable[Cell] | None = None, *,
                      unknown_open: bool = True) -> list[Cell] | None:
        """A shortest 4-connected path (BFS, neighbours in the seed's order) from ``start``
        (default the maze's start) to the nearest goal (default the maze's goals), or None
        when no goal is reachable; ValueError for a cell outside the maze."""
        return grid.shortest_path(self, self.start if start is None else start,
                                  self.goals if goals is None else goals,
                                  unknown_open=unknown_open)

    def reachable(self, start: Cell | None = None, *, unknown_open: bool = False) -> set[Cell]:
        """Every cell reachable from ``start`` (default the maze's start) by 4-moves."""
        g = grid.Grid.from_maze(self, unknown_open=unknown_open)
        return grid.reachable(self.start if start is None else start, g.moves)

    def known_count(self) -> int:
        """Number of edges whose state is known (interior and boundary)."""
        return int(np.count_nonzero(self.h != UNKNOWN) + np.count_nonzero(self.v != UNKNOWN))

    def cell_center(self, cell: Cell) -> tuple[float, float]:
        """Centre of ``cell`` in the map frame, metres."""
        return ((cell[0] + 0.5) * self.cell_size_m, (cell[1] + 0.5) * self.cell_size_m)

    def cell_at(self, x_m: float, y_m: float) -> Cell:
        """The cell containing map point (x_m, y_m), clamped into the maze."""
        i = min(max(int(x_m // self.cell_size_m), 0), self.width - 1)
        j = min(max(int(y_m // self.cell_size_m), 0), self.height - 1)
        return (i, j)

    # ----- messages -----------------------------------------------------------------
    def to_wallmap(self, *, stamp_ns: int, version: int, sensing: str = "") -> WallMap:
        return WallMap(stamp_ns=stamp_ns, width=self.width, height=self.height,
                       cell_size_m=self.cell_size_m, version=version,
                       h_walls=self.h.ravel().tolist(), v_walls=self.v.ravel().tolist(),
                       sensing=sensing)

    def update_from_wallmap(self, msg: WallMap) -> None:
        """Replace this map's edges with a received wall map of the same size."""
        if (msg.width, msg.height) != (self.width, self.height):
            raise ValueError(f"wall map is {msg.width}x{msg.height}, expected "
                             f"{self.width}x{self.height}")
        self.h = np.asarray(msg.h_walls, dtype=np.int8).reshape(self.height + 1, self.width)
        self.v = np.asarray(msg.v_walls, dtype=np.int8).reshape(self.height, self.width + 1)

    @classmethod
    def from_wallmap(cls, msg: WallMap, *, start: Cell = (0, 0),
                     goals: Sequence[Cell] | None = None) -> Maze:
        m = cls.empty(msg.width, msg.height, start=start, goals=goals,
                      cell_size_m=msg.cell_size_m)
        m.update_from_wallmap(msg)
        return m

    def to_info(self, *, stamp_ns: int = 0) -> MazeInfo:
        return MazeInfo(stamp_ns=stamp_ns, name=self.name, width=self.width,
                        height=self.height, cell_size_m=self.cell_size_m,
                        h_walls=self.h.ravel().tolist(), v_walls=self.v.ravel().tolist(),
                        start=self.start, goals=list(self.goals))

    @classmethod
    def from_info(cls, info: MazeInfo) -> Maze:
        m = cls.empty(info.width, info.height, start=tuple(info.start),  # type: ignore[arg-type]
                      goals=[tuple(g) for g in info.goals],  # type: ignore[misc]
                      cell_size_m=info.cell_size_m, name=info.name)
        m.h = np.asarray(info.h_walls, dtype=np.int8).reshape(info.height + 1, info.width)
        m.v = np.asarray(info.v_walls, dtype=np.int8).reshape(info.height, info.width + 1)
        return m

    def wall_segments(self, state: int = WALL) -> Iterator[tuple[float, float, float, float]]:
        """Edges in ``state`` as segments (x0, y0, x1, y1) in metres, map frame."""
        s = self.cell_size_m
        for j in range(self.height + 1):
            for i in range(self.width):
                if self.h[j, i] == state:
                    yield (i * s, j * s, (i + 1) * s, j * s)
        for j in range(self.height):
            for i in range(self.width + 1):
                if self.v[j, i] == state:
                    yield (i * s, j * s, i * s, (j + 1) * s)


def default_goals(width: int, height: int) -> tuple[Cell, ...]:
    """The centre of the maze: one cell for odd sizes, the 2 (or 4) centre cells for even."""
    xs = [width // 2] if width % 2 else [width // 2 - 1, width // 2]
    ys = [height // 2] if height % 2 else [height // 2 - 1, height // 2]
    return tuple((x, y) for y in ys for x in xs)


__all__ = ["DIRECTIONS", "DIRECTION_ORDER", "OPPOSITE", "Edge", "Maze", "default_goals",
           "edge_index", "OPEN", "WALL", "UNKNOWN"]
