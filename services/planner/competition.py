"""The micromouse competition run as a sequence of phases, on top of any planner.

A competitor does not stop at the goal. It goes through four phases:

- ``search``: reach a goal cell, planning with the free-space assumption (unknown open), as
  the ``reach`` task does;
- ``prove``: keep exploring until the shortest path from the start to the goal *with unknown
  walls open* is as long as the shortest path over *known-open* edges only. Then no unknown
  edge can give a shorter path: the path is proven. Until then it drives to the unknown edges
  that could still shorten it, nearest first (below);
- ``return``: drive back to the start over known-open edges only, still sensing (what it sees
  can give a shorter way home);
- ``speed_run``: drive the proven path (known-open edges only; with diagonal moves, diagonals
  through known-open corners) from the start to the goal.

The proof is on 4-moves: ``L_free`` (BFS, unknown open) <= true shortest <= ``L_known`` (BFS,
unknown closed), and once the two are equal all three are, for ever (more knowledge only raises
``L_free`` and lowers ``L_known``). An unknown edge between cells a and b "could still shorten
it" when a shortest free-space path uses it: ``d_start(a) + 1 + d_goal(b) == L_free`` (either
way round). Resolving such an edge either opens it (a step towards a known path of length
``L_free``) or closes it (``L_free`` may grow). Two ways to pick the next ones:

- ``strategy="line"`` (the reference mouse): the unknown edges of *one* shortest free-space path
  (the seed's BFS path from the start); the robot goes for the nearest of them;
- ``strategy="home"`` (the default): every unknown edge on *any* shortest free-space path; among
  the ones nearest the robot, those nearest the start first, so the proof is made on the way
  home as far as the maze lets it (the return is part of the run).

The robot senses the four walls of a cell it enters, so standing in either cell of an edge
resolves it: the targets are the cells of the candidate edges, handed to the planner as its
goal set (it plans to the nearest).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

from mazebot.common import grid as G
from mazebot.common.grid import Grid
from mazebot.common.maze import Maze
from mazebot.common.messages import UNKNOWN, WALL, Cell

from .base import Planner

Phase = Literal["search", "prove", "return", "speed_run", "done"]
PHASES: tuple[str, ...] = ("search", "prove", "return", "speed_run")
Strategy = Literal["home", "line"]
Task = Literal["reach", "competition"]
TASKS: tuple[Task, ...] = get_args(Task)


def closed_copy(known: Maze) -> Maze:
    """``known`` with every unknown edge a wall: the map of what is known to be open."""
    out = known.copy()
    out.h[out.h == UNKNOWN] = WALL
    out.v[out.v == UNKNOWN] = WALL
    return out


@dataclass
class Proof:
    """Where the proof stands on one map."""

    free_moves: int  #: shortest start -> goal, unknown open (-1: no path at all)
    known_moves: int  #: shortest start -> goal over known-open edges (-1: none yet)
    candidates: list[tuple[Cell, Cell]] = field(default_factory=list)
    #: moves from the start to every cell reachable from it, unknown open
    from_start: dict[Cell, int] = field(default_factory=dict, repr=False)

    @property
    def proven(self) -> bool:
        return self.free_moves >= 0 and self.free_moves == self.known_moves


def prove_state(known: Maze, start: Cell, goals: Sequence[Cell], *,
                strategy: Strategy = "home") -> Proof:
    """The proof's state in ``known`` and the unknown edges that could still shorten the
    path (as cell pairs), per ``strategy``."""
    free = Grid.from_maze(known)
    ds = free.distances([start])
    hits = [ds[g] for g in goals if g in ds]
    if not hits:
        return Proof(free_moves=-1, known_moves=-1, from_start=ds)
    l_free = min(hits)
    closed = Grid.from_maze(known, unknown_open=False)
    dk = closed.distances([start], until=goals)
    known_hits = [dk[g] for g in goals if g in dk]
    l_known = min(known_hits) if known_hits else -1
    proof = Proof(free_moves=l_free, known_moves=l_known, from_start=ds)
    if proof.proven:
        return proof
    if strategy == "line":
        path = G.fifo_search(start, set(goals), free.moves) or []
        proof.candidates = [(a, b) for a, b in zip(path, path[1:], strict=False)
                            if known.edge(G.edge_index(a, G.direction_of(a, b))) == UNKNOWN]
        return proof
    # a cell farther than l_free from the goals is on no shortest path
    dg = free.distances(goals, depth=l_free)
    far = l_free + 2
    h, v = free.h, free.v
    for a, da in ds.items():
        x, y = a
        # each edge once: east of a (v[y][x + 1]) and north of a (h[y + 1][x])
        for b, state in (((x + 1, y), v[y][x + 1]), ((x, y + 1), h[y + 1][x])):
            if state != UNKNOWN or b not in ds:
                continue
            if da + 1 + dg.get(b, far) == l_free or ds[b] + 1 + dg.get(a, far) == l_free:
                proof.candidates.append((a, b))
    return proof


class Competition:
    """The phases of a competition run for one robot; the grid explorer and the planner
    service's tracker both drive it.

    Call :meth:`arrive` whenever the robot stands at a cell's centre (with that cell's walls
    sensed), then :meth:`plan` for the path of the current phase from there. ``changes``
    records each phase change as ``(phase, cell)``, in order.
    """

    def __init__(self, planner: Planner, *, start: Cell, goals: Sequence[Cell],
                 strategy: Strategy = "home", speed_diagonal: bool | None = None,
                 sight: int = 0) -> None:
        self.planner = planner
        # Separate instances: incremental planners keep their state per map and goal set.
        self.home_planner = type(planner)(diagonal=False)
        self.start = (int(start[0]), int(start[1]))
        self.goals: tuple[Cell, ...] = tuple((int(g[0]), int(g[1])) for g in goals)
        self.strategy: Strategy = strategy
        self.sight = sight
        self.speed_diagonal = planner.diagonal if speed_diagonal is None else speed_diagonal
        self.phase: Phase = "search"
        self.changes: list[tuple[Phase, Cell]] = []
        self.speed_path: list[Cell] = []
        self.proof: Proof | None = None
        self._proof_key: tuple[bytes, bytes] | None = None

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def _enter(self, phase: Phase, cell: Cell) -> None:
        self.phase = phase
        self.changes.append((phase, cell))

    def arrive(self, known: Maze, cell: Cell) -> bool:
        """The robot is at the centre of ``cell``: advance the phase when this ends it (and
        when the path got proven meanwhile). Returns True when the phase changed."""
        before = len(self.changes)
        for _ in range(len(PHASES) + 1):
            if self.phase == "search" and cell in self.goals:
                self._enter("prove", cell)
            elif self.phase == "prove" and self._proven(known):
                self._enter("return", cell)
            elif self.phase == "return" and cell == self.start:
                self.speed_path = speed_path(known, self.start, self.goals,
                                             diagonal=self.speed_diagonal) or []
                self._enter("speed_run", cell)
            elif self.phase == "speed_run" and cell in self.goals:
                self._enter("done", cell)
            else:
                break
        return len(self.changes) != before

    def _proven(self, known: Maze) -> bool:
        key = (known.h.tobytes(), known.v.tobytes())
        if self.proof is None or key != self._proof_key:
            self.proof = prove_state(known, self.start, self.goals, strategy=self.strategy)
            self._proof_key = key
        return self.proof.proven

    def plan(self, known: Maze, cell: Cell) -> list[Cell] | None:
        """The path of the current phase from ``cell`` (None: no path, the run cannot go on).
        In ``prove`` the path may already be proven by what was sensed on the way: then
        the phase becomes ``return`` here."""
        if self.phase == "search":
            return self.planner.plan(known, cell, self.goals)
        if self.phase == "prove":
            if self._proven(known):
                self._enter("return", cell)
                return self.plan(known, cell)
            assert self.proof is not None
            if self.proof.free_moves < 0:
                return None
            return self.planner.plan(known, cell, self._targets(known, cell))
        if self.phase == "return":
            return self.home_planner.plan(closed_copy(known), cell, (self.start,))
        if self.phase == "speed_run":
            if cell in self.speed_path:
                return self.speed_path[self.speed_path.index(cell):]
            return self.home_planner.plan(closed_copy(known), cell, self.goals)
        return [cell]

    def _targets(self, known: Maze, cell: Cell) -> list[Cell]:
        assert self.proof is not None
        cells = list(dict.fromkeys(c for e in self.proof.candidates for c in e))
        if self.strategy == "line":
            return cells
        free = Grid.from_maze(known)
        if self.sight > 0:
            cells = list(dict.fromkeys(c for e in cells for c in _seen_from(free, e, self.sight)))
        dr = free.distances([cell], until=set(cells))
        ds = self.proof.from_start  # the proof was made on this map (plan checks first)
        reach = [c for c in cells if c in dr]
        if not reach:
            return cells
        best = min(dr[c] for c in reach)
        near = [c for c in reach if dr[c] == best]
        home = min(ds.get(c, 0) for c in near)
        return [c for c in near if ds.get(c, 0) == home]


def _seen_from(free: Grid, cell: Cell, sight: int) -> list[Cell]:
    """Cells from which line-of-sight sensing of ``sight`` cells would sense ``cell``'s walls:
    ``cell`` and the cells up to ``sight`` straight steps away through edges not known to be
    walls (an unknown one on the way is sensed first: progress either way)."""
    out = [cell]
    x, y = cell
    for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        c = (x, y)
        for _ in range(sight):
            n = (c[0] + dx, c[1] + dy)
            if not free.in_bounds(n) or not free.passable(c, n):
                break
            out.append(n)
            c = n
    return out


def speed_path(known: Maze, start: Cell, goals: Sequence[Cell], *,
               diagonal: bool = False) -> list[Cell] | None:
    """The speed run's path: shortest start -> goal over known-open edges (diagonals through
    known-open corners with ``diagonal``)."""
    return G.shortest_path(known, start, goals, diagonal=diagonal, unknown_open=False)


def segments(path: Sequence[Cell]) -> list[Cell]:
    """The corners of a path: its first cell, every cell where the direction changes, its
    last cell. Consecutive moves in one direction (straight or diagonal) are one segment."""
    if len(path) < 2:
        return list(path)
    out = [path[0]]
    for a, b, c in zip(path, path[1:], path[2:], strict=False):
        if (b[0] - a[0], b[1] - a[1]) != (c[0] - b[0], c[1] - b[1]):
            out.append(b)
    out.append(path[-1])
    return out
