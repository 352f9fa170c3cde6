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
from .timeproof import TimeProof, fastest_path, prove_time_state

Phase = Literal["search", "prove", "return", "speed_run", "done"]
PHASES: tuple[str, ...] = ("search", "prove", "return", "speed_run")
Strategy = Literal["home", "line"]
#: What the proof and the speed run optimise: the fewest cells, or the least time in the
#: time model (docs/planners.md#the-time-model; :mod:`.timeproof`).
Objective = Literal["cells", "time"]
OBJECTIVES: tuple[Objective, ...] = get_args(Objective)
#: ``--objective``'s help, the same on every command that takes it.
OBJECTIVE_HELP = ("competition: prove and drive the path of fewest cells (default) or the "
                  "fastest in the time model (docs/planners.md#the-time-model)")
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
    return _prove(Grid.from_maze(known), known, start, goals, strategy=strategy)


def _prove(free: Grid, known: Maze, start: Cell, goals: Sequence[Cell], *,
           strategy: Strategy) -> Proof:
    """:func:`prove_state` on ``free``, the grid of ``known`` with unknown edges open (the
    competition keeps one per map). The searches run on flat cell indices
    (:meth:`Grid.bfs`)."""
    s, gs = free.index(start), [free.index(g) for g in goals]
    ds, order = free.bfs([s])
    from_start = {free.cells[i]: ds[i] for i in order}
    hits = [ds[g] for g in gs if ds[g] >= 0]
    if not hits:
        return Proof(free_moves=-1, known_moves=-1, from_start=from_start)
    l_free = min(hits)
    closed = Grid.from_maze(known, unknown_open=False)
    dk, _ = closed.bfs([s], until=gs)
    known_hits = [dk[g] for g in gs if dk[g] >= 0]
    l_known = min(known_hits) if known_hits else -1
    proof = Proof(free_moves=l_free, known_moves=l_known, from_start=from_start)
    if proof.proven:
        return proof
    if strategy == "line":
        path = G.fifo_search(start, set(goals), free.moves) or []
        proof.candidates = [(a, b) for a, b in zip(path, path[1:], strict=False)
                            if known.edge(G.edge_index(a, G.direction_of(a, b))) == UNKNOWN]
        return proof
    # a cell farther than l_free from the goals is on no shortest path
    dg, _ = free.bfs(gs, depth=l_free)
    proof.candidates = _candidates(free, known, ds, order, dg, l_free)
    return proof


def _candidates(free: Grid, known: Maze, ds: list[int], order: list[int], dg: list[int],
                l_free: int) -> list[tuple[Cell, Cell]]:
    """The unknown edges between cells a and b with ``d_start(a) + 1 + d_goal(b) == l_free``
    (either way round), given the distances by flat index (-1: not reached), as cell
    pairs: each edge once, as the edge east or north of its cell a, in the order the
    start's search reached a, east before north."""
    far = l_free + 2  # farther from the goals than any shortest path goes
    to_goal = [d if d >= 0 else far for d in dg]
    east, north = _unknown_masks(known)
    cells, w = free.cells, free.width
    out: list[tuple[Cell, Cell]] = []
    # b, on the other side of an unknown edge from a reached cell a, is reached too.
    for a in order:
        if east[a]:
            b = a + 1
            if ds[a] + 1 + to_goal[b] == l_free or ds[b] + 1 + to_goal[a] == l_free:
                out.append((cells[a], cells[b]))
        if north[a]:
            b = a + w
            if ds[a] + 1 + to_goal[b] == l_free or ds[b] + 1 + to_goal[a] == l_free:
                out.append((cells[a], cells[b]))
    return out


def _unknown_masks(known: Maze) -> tuple[list[bool], list[bool]]:
    """By flat cell index: whether the edge east of the cell, and the one north of it, is
    unknown with a cell on its other side."""
    east = known.v[:, 1:] == UNKNOWN
    east[:, -1] = False
    north = known.h[1:] == UNKNOWN
    north[-1] = False
    return east.ravel().tolist(), north.ravel().tolist()


class Competition:
    """The phases of a competition run for one robot; the grid explorer and the planner
    service's tracker both drive it.

    Call :meth:`arrive` whenever the robot stands at a cell's centre (with that cell's walls
    sensed), then :meth:`plan` for the path of the current phase from there. ``changes``
    records each phase change as ``(phase, cell)``, in order.
    """

    def __init__(self, planner: Planner, *, start: Cell, goals: Sequence[Cell],
                 strategy: Strategy = "home", speed_diagonal: bool | None = None,
                 sight: int = 0, objective: Objective = "cells") -> None:
        if objective not in OBJECTIVES:
            raise ValueError(f"objective {objective!r} is not one of {', '.join(OBJECTIVES)}")
        self.objective: Objective = objective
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
        self.proof: Proof | TimeProof | None = None
        self._proof_key: tuple[bytes, bytes] | None = None
        self._free: Grid | None = None  # the map of the proof, unknown edges open
        self._sought: tuple[list[Cell], list[int]] | None = None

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
                find = fastest_path if self.objective == "time" else speed_path
                self.speed_path = find(known, self.start, self.goals,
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
            # One free-space grid per map: the proof and the targets search the same one.
            self._free = Grid.from_maze(known)
            if self.objective == "time":
                # The fastest path, with the speed run's moves: its diagonals too.
                self.proof = prove_time_state(known, self.start, self.goals,
                                              diagonal=self.speed_diagonal)
            else:
                self.proof = _prove(self._free, known, self.start, self.goals,
                                    strategy=self.strategy)
            self._proof_key = key
            self._sought = None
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
            return self.planner.plan(known, cell, self._targets(cell))
        if self.phase == "return":
            return self.home_planner.plan(closed_copy(known), cell, (self.start,))
        if self.phase == "speed_run":
            if cell in self.speed_path:
                return self.speed_path[self.speed_path.index(cell):]
            return self.home_planner.plan(closed_copy(known), cell, self.goals)
        return [cell]

    def _targets(self, cell: Cell) -> list[Cell]:
        """The cells to plan to next from ``cell``, on the map of the proof (:meth:`plan`
        checks the proof first)."""
        assert self.proof is not None and self._free is not None
        cells, indices = self._sought_cells()
        if self.strategy == "line":
            return list(cells)
        free = self._free
        dr, _ = free.bfs([free.index(cell)], until=indices)
        reach = [(c, dr[i]) for c, i in zip(cells, indices, strict=True) if dr[i] >= 0]
        if not reach:
            return list(cells)
        best = min(d for _, d in reach)
        near = [c for c, d in reach if d == best]
        ds = self.proof.from_start
        home = min(ds.get(c, 0) for c in near)
        return [c for c in near if ds.get(c, 0) == home]

    def _sought_cells(self) -> tuple[list[Cell], list[int]]:
        """The cells whose sensing resolves a candidate edge, with their flat indices: the
        candidates' cells and, with ``sight``, the cells line-of-sight sensing of ``sight``
        cells would sense them from, up to ``sight`` straight steps away through edges not
        known to be walls (an unknown one on the way is sensed first: progress either
        way). Kept per map, as the proof is: the robot often plans again before it senses
        anything new."""
        assert self.proof is not None and self._free is not None
        if self._sought is None:
            free = self._free
            indices = list(dict.fromkeys(free.index(c) for e in self.proof.candidates
                                         for c in e))
            if self.strategy == "home" and self.sight > 0:
                indices = free.straight_reach(indices, self.sight)
            self._sought = ([free.cells[i] for i in indices], indices)
        return self._sought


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
