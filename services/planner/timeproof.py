"""The competition's proof with the time objective (``--objective time``): prove the fastest
path in the time model (docs/planners.md#the-time-model), not the one of fewest cells.

The bound is the cells proof's, on time: the **optimistic time** is the time-optimal path's
with every unknown edge open (and a diagonal allowed through a corner whose edges are not
known to be walls); the **known time** is the time-optimal path's over known-open edges
(diagonals through known-open corners). The optimistic time never exceeds the true optimum
and the known time never falls below it, so when the two are equal the known path is the
fastest there is. Until then the unknown edges of the optimistic path are the ones that
could still make a faster path: the robot goes to sense them, nearest first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from mazebot.common import grid as G
from mazebot.common.grid import Grid
from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, UNKNOWN, Cell
from mazebot.common.timemodel import EPS_S, ModelLimits, fastest

#: The speed run's limits (the shipped controller.toml's; a test keeps them equal).
LIMITS = ModelLimits()


@dataclass
class TimeProof:
    """Where the time proof stands on one map (the fields the competition reads, as the
    cells proof's :class:`~.competition.Proof`)."""

    free_s: float  #: optimistic time (inf: no path at all)
    known_s: float  #: time over known-open edges (inf: none yet)
    candidates: list[tuple[Cell, Cell]] = field(default_factory=list)
    #: moves from the start to every cell reachable from it, unknown open (tie-breaking)
    from_start: dict[Cell, int] = field(default_factory=dict, repr=False)
    path: list[Cell] = field(default_factory=list)

    @property
    def proven(self) -> bool:
        return self.free_s < float("inf") and self.known_s <= self.free_s + EPS_S

    @property
    def free_moves(self) -> int:
        """-1 when no path exists even with every unknown edge open (the run cannot go
        on), as the cells proof says it."""
        return -1 if self.free_s == float("inf") else len(self.path) - 1


def optimistic(known: Maze) -> Maze:
    """``known`` with every unknown edge open: the best the maze can still be."""
    out = known.copy()
    out.h[out.h == UNKNOWN] = OPEN
    out.v[out.v == UNKNOWN] = OPEN
    return out


def _edges_of_move(a: Cell, b: Cell) -> list[tuple[Cell, Cell]]:
    """The edges a move depends on, as the cell pairs they separate: a 4-move its own
    edge; a diagonal the four edges meeting at the corner it passes."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    if abs(dx) + abs(dy) == 1:
        return [(a, b)]
    side1, side2 = (a[0] + dx, a[1]), (a[0], a[1] + dy)
    return [(a, side1), (a, side2), (side1, b), (side2, b)]


def prove_time_state(known: Maze, start: Cell, goals: Sequence[Cell], *,
                     diagonal: bool = False, lim: ModelLimits = LIMITS) -> TimeProof:
    """The time proof's state in ``known`` and the unknown edges of the optimistic path (as
    cell pairs, in path order)."""
    best = fastest(optimistic(known), start, goals, lim, diagonal=diagonal)
    sure = fastest(known, start, goals, lim, diagonal=diagonal)
    proof = TimeProof(free_s=best.time_s, known_s=sure.time_s, path=best.path or [],
                      from_start=Grid.from_maze(known).distances([start]))
    if proof.proven or best.path is None:
        return proof
    seen: dict[tuple[Cell, Cell], None] = {}
    for a, b in zip(best.path, best.path[1:], strict=False):
        for c, d in _edges_of_move(a, b):
            if known.edge(G.edge_index(c, G.direction_of(c, d))) == UNKNOWN:
                seen.setdefault((c, d), None)
    proof.candidates = list(seen)
    return proof


def fastest_path(known: Maze, start: Cell, goals: Sequence[Cell], *, diagonal: bool = False,
                 lim: ModelLimits = LIMITS) -> list[Cell] | None:
    """The speed run's path with the time objective: the time-optimal path over known-open
    edges."""
    return fastest(known, start, goals, lim, diagonal=diagonal).path
