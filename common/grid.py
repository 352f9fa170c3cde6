"""The maze grid: directions, edges, moves and the searches over them.

One module holds what every part of the stack needs to walk the grid (the maze model, the
file formats, the generator, the planners, the explorer, range detection), so the move order
is the same everywhere. That order matters: the seed planner expands +x, +y, -x, -y (then the
diagonals) and the seed's traversal, move for move, depends on it
(docs/seed.md#free-space-planner).

Cells are ``(x, y)``: x east, y north, (0, 0) the south-west cell. An edge is
``("h", j, i)``, the horizontal edge on the south side of cell (i, j), or ``("v", j, i)``, the
vertical edge on the west side of cell (i, j). Edge states are -1 unknown, 0 open, 1 wall.

The searches a run repeats every move (:meth:`Grid.bfs`, :meth:`Grid.steps`) number the cells
``y * width + x`` (:func:`cell_table`) and keep lists by that index instead of dicts of cells.

This module knows nothing of :class:`common.maze.Maze` (the model builds on it, not the
reverse): anything with ``width``, ``height`` and the ``h`` / ``v`` edge arrays will do.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections import deque
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from typing import Protocol

import numpy as np

from .errors import ConfigError
from .messages import OPEN, UNKNOWN, WALL, Cell

#: An edge of the wall map: ("h", j, i) south edge of cell (i, j), ("v", j, i) west edge.
Edge = tuple[str, int, int]

#: Direction name -> (dx, dy), in the seed planner's expansion order (+x, +y, -x, -y).
DIRECTIONS: dict[str, tuple[int, int]] = {"E": (1, 0), "N": (0, 1), "W": (-1, 0), "S": (0, -1)}
DIRECTION_ORDER: tuple[str, ...] = tuple(DIRECTIONS)
OPPOSITE: dict[str, str] = {"E": "W", "W": "E", "N": "S", "S": "N"}
#: 4-moves in the seed's expansion order +x, +y, -x, -y.
STEPS4: tuple[Cell, ...] = tuple(DIRECTIONS.values())
#: Diagonal moves, counter-clockwise from +x+y (tried after the four straight moves).
STEPS_DIAG: tuple[Cell, ...] = ((1, 1), (-1, 1), (-1, -1), (1, -1))
SQRT2 = math.sqrt(2.0)

#: Allowed moves from a cell with their costs, in expansion order.
Moves = Callable[[Cell], Iterable[tuple[Cell, float]]]


def parse_cells(text: str, *, what: str = "--starts") -> list[Cell]:
    """Cells written ``"x,y;x,y"`` (spaces allowed); a part that is not two integers is a
    ConfigError naming ``what`` and the part."""
    cells: list[Cell] = []
    for part in (p.strip() for p in text.split(";") if p.strip()):
        try:
            x, y = (int(v) for v in part.split(","))
        except ValueError:
            raise ConfigError(f"{what}: {part!r} is not a cell x,y") from None
        cells.append((x, y))
    return cells


def step(cell: Cell, direction: str) -> Cell:
    """The cell one step from ``cell`` in ``direction`` (maybe outside the maze)."""
    dx, dy = DIRECTIONS[direction]
    return (cell[0] + dx, cell[1] + dy)


def direction_of(a: Cell, b: Cell) -> str:
    """The direction of the 4-move a -> b; ValueError when a and b are not 4-neighbours."""
    offset = (b[0] - a[0], b[1] - a[1])
    for d, delta in DIRECTIONS.items():
        if delta == offset:
            return d
    raise ValueError(f"{a} -> {b} is not a move to a 4-neighbour")


def edge_index(cell: Cell, direction: str) -> Edge:
    """The edge on the ``direction`` side of ``cell``: ("h", row j, column i) or
    ("v", row j, column i). A cell's east edge is its east neighbour's west edge, and so on:
    each edge is stored once."""
    x, y = cell
    if direction == "E":
        return "v", y, x + 1
    if direction == "W":
        return "v", y, x
    if direction == "N":
        return "h", y + 1, x
    if direction == "S":
        return "h", y, x
    raise ValueError(f"unknown direction {direction!r}")


def neighbours(cell: Cell, passable: Callable[[Cell, str], bool]) -> Iterator[Cell]:
    """The 4-neighbours of ``cell`` that ``passable(cell, direction)`` allows, in the seed's
    order +x, +y, -x, -y."""
    for d in DIRECTION_ORDER:
        if passable(cell, d):
            yield step(cell, d)


class WallArrays(Protocol):
    """A wall map: its size and the two edge arrays (``h`` of shape (height + 1, width),
    ``v`` of shape (height, width + 1))."""

    width: int
    height: int
    h: np.ndarray
    v: np.ndarray


@functools.lru_cache(maxsize=16)
def cell_table(width: int, height: int) -> tuple[Cell, ...]:
    """Every cell of a ``width`` x ``height`` grid by its flat index ``y * width + x`` (row
    by row from the south-west cell): the searches that run per move index lists by it."""
    return tuple((x, y) for y in range(height) for x in range(width))


def _open_masks(h: np.ndarray, v: np.ndarray) -> list[list[bool]]:
    """For each direction E, N, W, S, by flat cell index: whether the 4-move that way is
    allowed (the edge is not a wall and the neighbour is inside the map). Built with numpy
    once per map, so a search reads one list item per move instead of two nested ones and a
    bounds test."""
    open_h, open_v = h != WALL, v != WALL
    # A move across the boundary leaves the map, whatever the boundary edge holds.
    open_h[0] = open_h[-1] = False
    open_v[:, 0] = open_v[:, -1] = False
    return [m.ravel().tolist()
            for m in (open_v[:, 1:], open_h[1:], open_v[:, :-1], open_h[:-1])]


class Grid:
    """The move graph of a wall map: edge states as nested Python lists (fast scalar access)
    plus the move rules.

    A 4-move between neighbouring cells is allowed unless the edge between them is a wall; an
    unknown edge counts as open (the planners' free-space assumption) unless the grid was
    built with ``unknown_open=False``. A diagonal move (with ``diagonal``) is allowed only
    when the four edges meeting at the corner it passes are all known open: the robot moves
    diagonally only through space it has seen. Out of bounds is never passable. A 4-move
    costs 1, a diagonal sqrt(2).

    Besides ``h`` and ``v``, the grid keeps what its searches read per move: the 4-move masks
    by flat cell index (:func:`cell_table`) and, per cell, its moves as flat indices
    (:meth:`steps`, built when first asked). Change edges through :meth:`set_edge`, which
    keeps both up to date.
    """

    def __init__(self, width: int, height: int, *, diagonal: bool = False,
                 unknown_open: bool = True) -> None:
        n = width * height
        self._fill(width, height, [[WALL] * width for _ in range(height + 1)],
                   [[WALL] * (width + 1) for _ in range(height)],
                   [[False] * n for _ in DIRECTION_ORDER], diagonal=diagonal,
                   unknown_open=unknown_open)

    def _fill(self, width: int, height: int, h: list[list[int]], v: list[list[int]],
              allowed: list[list[bool]], *, diagonal: bool, unknown_open: bool) -> None:
        self.width = width
        self.height = height
        self.diagonal = diagonal
        self.unknown_open = unknown_open
        self.h = h
        self.v = v
        #: the cell of each flat index
        self.cells = cell_table(width, height)
        self._open = allowed  # the 4-move masks, E, N, W, S
        self._steps: list[tuple[tuple[int, float], ...] | None] = [None] * (width * height)

    @classmethod
    def from_maze(cls, walls: WallArrays, *, diagonal: bool = False,
                  unknown_open: bool = True) -> Grid:
        h, v = walls.h, walls.v
        if not unknown_open:
            # Unknown edges block 4-moves like walls; diagonals need known-open edges anyway.
            h, v = np.where(h == UNKNOWN, WALL, h), np.where(v == UNKNOWN, WALL, v)
        # Filled in directly, not through __init__, whose all-wall lists would be thrown
        # away: the explorer builds a grid every few moves.
        g = cls.__new__(cls)
        g._fill(walls.width, walls.height, h.tolist(), v.tolist(), _open_masks(h, v),
                diagonal=diagonal, unknown_open=unknown_open)
        return g

    def in_bounds(self, c: Cell) -> bool:
        return 0 <= c[0] < self.width and 0 <= c[1] < self.height

    def index(self, c: Cell) -> int:
        """The flat index of cell ``c`` (in bounds): ``y * width + x``."""
        return c[1] * self.width + c[0]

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

    def steps(self, i: int) -> tuple[tuple[int, float], ...]:
        """:meth:`moves` of the cell with flat index ``i``, as (flat index, cost) pairs in the
        same order. Kept per cell until :meth:`set_edge` changes one of its moves: a planner
        that searches the same grid move after move reads them from here."""
        out = self._steps[i]
        if out is None:
            w = self.width
            out = tuple((n[1] * w + n[0], cost) for n, cost in self.moves(self.cells[i]))
            self._steps[i] = out
        return out

    def distances(self, sources: Iterable[Cell], *, until: Collection[Cell] = (),
                  depth: int | None = None) -> dict[Cell, int]:
        """:func:`bfs_distances` over this grid's moves: the number of moves from the nearest
        source to every reachable cell, in the order the search reached them. With
        ``until``, the search stops once every cell as near as the nearest of those cells
        has its distance (farther ones may be missing); with ``depth``, cells farther than
        that are left out. (:meth:`bfs` is the same search on flat indices.) Raises
        ValueError for a source outside the map."""
        sources = list(sources)
        for s in sources:
            if not self.in_bounds(s):
                raise ValueError(f"cell {s} is outside the {self.width}x{self.height} map")
        dist, order = self.bfs([self.index(s) for s in sources],
                               until=[self.index(c) for c in until if self.in_bounds(c)],
                               depth=depth)
        cells = self.cells
        return {cells[i]: dist[i] for i in order}

    def bfs(self, sources: Iterable[int], *, until: Collection[int] = (),
            depth: int | None = None) -> tuple[list[int], list[int]]:
        """Breadth-first search over flat cell indices (see :meth:`distances` for ``until``
        and ``depth``): the number of moves from the nearest source by index (-1 where not
        reached) and the indices reached, in the order reached. The explorer's proof and
        targets run several of these per move, hence lists instead of dicts of cells."""
        n = self.width * self.height
        dist = [-1] * n
        order: list[int] = []
        for s in sources:
            if dist[s] < 0:
                dist[s] = 0
                order.append(s)
        stop = set(until)
        limit = n if depth is None else depth  # n: beyond any distance in the grid
        if any(s in stop for s in order):
            limit = 0
        if self.diagonal:
            self._bfs_steps(dist, order, stop, limit)
            return dist, order
        east, north, west, south = self._open
        w = self.width
        # The four moves unrolled, in the seed's order E, N, W, S: this loop is the
        # explorer's hottest, and a loop over the directions costs it a quarter more.
        for c in order:
            d = dist[c]
            if d >= limit:
                break
            d += 1
            if east[c] and dist[c + 1] < 0:
                dist[c + 1] = d
                order.append(c + 1)
                if c + 1 in stop and d < limit:
                    limit = d
            if north[c] and dist[c + w] < 0:
                dist[c + w] = d
                order.append(c + w)
                if c + w in stop and d < limit:
                    limit = d
            if west[c] and dist[c - 1] < 0:
                dist[c - 1] = d
                order.append(c - 1)
                if c - 1 in stop and d < limit:
                    limit = d
            if south[c] and dist[c - w] < 0:
                dist[c - w] = d
                order.append(c - w)
                if c - w in stop and d < limit:
                    limit = d
        return dist, order

    def _bfs_steps(self, dist: list[int], order: list[int], stop: set[int],
                   limit: int) -> None:
        """:meth:`bfs` over every move (diagonals too), in :meth:`moves` order."""
        for c in order:
            d = dist[c]
            if d >= limit:
                break
            d += 1
            for m, _ in self.steps(c):
                if dist[m] < 0:
                    dist[m] = d
                    order.append(m)
                    if m in stop and d < limit:
                        limit = d

    def straight_reach(self, sources: Iterable[int], length: int) -> list[int]:
        """Flat indices: each source, followed by the cells up to ``length`` straight
        4-moves from it as far as the moves are allowed (towards E, N, W, then S, nearest
        first each way), each index once, where it first comes."""
        w = self.width
        rays = list(zip(self._open, (1, w, -1, -w), strict=True))
        out: dict[int, None] = {}
        for s in sources:
            out[s] = None
            for allowed, offset in rays:
                i = s
                for _ in range(length):
                    if not allowed[i]:
                        break
                    i += offset
                    out[i] = None
        return list(out)

    def passable(self, a: Cell, b: Cell) -> bool:
        """True when the edge between 4-neighbours ``a`` and ``b`` (both in bounds) is not a
        wall: the straight move between them is allowed."""
        (ax, ay), (bx, by) = a, b
        if ay == by:
            return self.v[ay][max(ax, bx)] != WALL
        return self.h[max(ay, by)][ax] != WALL

    def cost(self, a: Cell, b: Cell) -> float:
        """Cost of the single move a -> b, ``inf`` when it is not allowed (read from
        :meth:`steps` when ``a`` is in bounds: the explorer checks every move it makes)."""
        if self.in_bounds(a):
            if self.in_bounds(b):
                j = self.index(b)
                for m, c in self.steps(self.index(a)):
                    if m == j:
                        return c
            return math.inf
        for n, c in self.moves(a):
            if n == b:
                return c
        return math.inf

    def set_edge(self, e: Edge, state: int) -> None:
        grid, j, i = e
        if state == UNKNOWN and not self.unknown_open:
            state = WALL
        (self.h if grid == "h" else self.v)[j][i] = state
        allowed, w = state != WALL, self.width
        east, north, west, south = self._open
        if grid == "h" and 0 < j < self.height and 0 <= i < w:
            north[(j - 1) * w + i] = south[j * w + i] = allowed
        elif grid == "v" and 0 < i < w and 0 <= j < self.height:
            east[j * w + i - 1] = west[j * w + i] = allowed
        for c in self.edge_cells(e):
            self._steps[c[1] * w + c[0]] = None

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


# ----- searches --------------------------------------------------------------------------------
def _walk_back(parent: dict[Cell, Cell], start: Cell, end: Cell) -> list[Cell]:
    path = [end]
    while path[-1] != start:
        path.append(parent[path[-1]])
    return path[::-1]


def fifo_search(start: Cell, goals: Collection[Cell], moves: Moves) -> list[Cell] | None:
    """The seed's search (docs/seed.md#free-space-planner): a FIFO queue, a cell re-queued
    whenever a strictly cheaper cost to it is found, the goal test when a cell is *taken*
    from the queue. With unit costs this is breadth-first search and gives a shortest path;
    the path follows the order of ``moves`` among equal ones. None when the queue runs empty
    (no goal reachable)."""
    goal_set = set(goals)
    cost: dict[Cell, float] = {start: 0.0}
    parent: dict[Cell, Cell] = {}
    queue: deque[Cell] = deque([start])
    while queue:
        cur = queue.popleft()
        if cur in goal_set:
            return _walk_back(parent, start, cur)
        cur_cost = cost[cur]
        for n, move_cost in moves(cur):
            new = cur_cost + move_cost
            if new < cost.get(n, math.inf):
                cost[n] = new
                parent[n] = cur
                queue.append(n)
    return None


def astar(start: Cell, goals: Collection[Cell], moves: Moves, *,
          diagonal: bool = False) -> list[Cell] | None:
    """A* to the nearest goal with the Manhattan (octile with ``diagonal``) heuristic to the
    nearest goal: admissible and consistent, so the first goal taken ends a shortest path.
    Ties on f go to the larger g (the deeper node keeps A* on one of many equal paths instead
    of widening over all of them), then to the earlier insertion."""
    goal_set = set(goals)

    def h(c: Cell) -> float:
        return min(heuristic(c, g, diagonal=diagonal) for g in goal_set)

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
            return _walk_back(parent, start, cur)
        closed.add(cur)
        cur_g = -neg_g
        for n, move_cost in moves(cur):
            if n in closed:
                continue
            new = cur_g + move_cost
            if new < g_cost.get(n, math.inf):
                g_cost[n] = new
                parent[n] = cur
                counter += 1
                heapq.heappush(heap, (new + h(n), -new, counter, n))
    return None


def bfs_distances(sources: Iterable[Cell], moves: Moves) -> dict[Cell, int]:
    """Number of moves from the nearest source to every cell reachable from one (move costs
    ignored: every move counts 1)."""
    dist = {s: 0 for s in sources}
    queue: deque[Cell] = deque(dist)
    while queue:
        c = queue.popleft()
        d = dist[c] + 1
        for n, _ in moves(c):
            if n not in dist:
                dist[n] = d
                queue.append(n)
    return dist


def dijkstra_distances(sources: Iterable[Cell], moves: Moves, *,
                       eps: float = 1e-9) -> dict[Cell, float]:
    """Cost of the cheapest route from the nearest source to every reachable cell; a cost is
    only lowered by more than ``eps`` (sums of sqrt(2) differ in the last bits)."""
    dist = {s: 0.0 for s in sources}
    heap = [(0.0, s) for s in dist]
    done: set[Cell] = set()
    while heap:
        d, c = heapq.heappop(heap)
        if c in done:
            continue
        done.add(c)
        for n, move_cost in moves(c):
            nd = d + move_cost
            if nd < dist.get(n, math.inf) - eps:
                dist[n] = nd
                heapq.heappush(heap, (nd, n))
    return dist


def reachable(start: Cell, moves: Moves) -> set[Cell]:
    """Every cell reachable from ``start`` (``start`` included)."""
    return set(bfs_distances([start], moves))


def shortest_path(walls: WallArrays, start: Cell, goals: Iterable[Cell], *,
                  diagonal: bool = False, unknown_open: bool = True) -> list[Cell] | None:
    """A shortest path from ``start`` to the nearest of ``goals`` in a wall map, both ends
    included, or None when no goal is reachable. 4-moves: the seed's breadth-first search
    (the seed's definition of the shortest path found, docs/seed.md#figures-reproduced, ties
    in the order +x, +y, -x, -y); with diagonal moves A* (the seed's FIFO search is not
    exact with sqrt(2) costs). Raises ValueError for a cell outside the map."""
    s = (int(start[0]), int(start[1]))
    goal_set = {(int(g[0]), int(g[1])) for g in goals}
    grid = Grid.from_maze(walls, diagonal=diagonal, unknown_open=unknown_open)
    for c in (s, *goal_set):
        if not grid.in_bounds(c):
            raise ValueError(f"cell {c} is outside the {grid.width}x{grid.height} map")
    if diagonal:
        return astar(s, goal_set, grid.moves, diagonal=True)
    return fifo_search(s, goal_set, grid.moves)

