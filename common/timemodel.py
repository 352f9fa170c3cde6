"""The time a path takes the robot that drives it (docs/planners.md#the-time-model): one
model, used by the competition planner's time objective, the reports and the tests.

A path is driven as the speed run drives it (services/controller/profile.py): a run of cells
in one direction (straight, or diagonal through known-open corners) is one **segment**,
driven from standstill to standstill on a trapezoidal speed profile; between segments the
robot **turns in place** on a trapezoidal angular profile. So:

- a segment of length ``L``: ``L / v`` plus ``v / a`` (the time lost speeding up and
  slowing down) when ``L >= v^2 / a``, else ``2 sqrt(L / a)`` (a triangle: top speed not
  reached);
- a turn of ``theta``: ``theta / w + w / alpha`` when ``theta >= w^2 / alpha``, else
  ``2 sqrt(theta / alpha)``.

The limits are the speed run's: ``max_linear_mps``, ``max_angular_radps`` (the controller's
saturation) and the ``[speed]`` accelerations of ``deploy/controller.toml`` (2.5 m/s^2 and
3.2 rad/s^2, from the ROBOTIS Burger parameters).

:func:`fastest` finds the time-optimal path: a Dijkstra search over (cell, heading) states,
exact for this model because a segment's cost is its length's plus one constant per segment
start once the segment is long enough for the top speed (a cell is 1 m, the top speed is
reached within 0.02 m); that holds for every segment of whole cells at these limits, and the
search checks it (``ModelLimits.linear_ramp_m``).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence

import msgspec

from .grid import Grid
from .maze import Maze
from .messages import Cell

#: (dx, dy) of the four straight and four diagonal directions; index = heading id
DIRS: tuple[Cell, ...] = ((1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (-1, -1), (1, -1))
_ANGLE = [math.atan2(dy, dx) for dx, dy in DIRS]
#: times equal within this are equal (sums of sqrt(2) differ in their last bits)
EPS_S = 1e-6


class ModelLimits(msgspec.Struct, frozen=True, kw_only=True):
    """The speed run's limits (SI units)."""

    max_linear_mps: float = 0.22
    max_angular_radps: float = 2.84
    max_linear_accel_mps2: float = 2.5
    max_angular_accel_radps2: float = 3.2
    cell_size_m: float = 1.0

    @property
    def linear_ramp_m(self) -> float:
        """The shortest segment that reaches the top speed (m)."""
        return self.max_linear_mps ** 2 / self.max_linear_accel_mps2


def _trapezoid_s(distance: float, top: float, accel: float) -> float:
    """Seconds to cover ``distance`` from rest to rest at most ``top`` fast, speeding up and
    slowing down at ``accel``: a trapezoid, or a triangle when the top is not reached."""
    if distance <= 0:
        return 0.0
    if distance >= top * top / accel:
        return distance / top + top / accel
    return 2.0 * math.sqrt(distance / accel)


def segment_s(length_m: float, lim: ModelLimits) -> float:
    """Seconds to drive ``length_m`` from standstill to standstill."""
    return _trapezoid_s(length_m, lim.max_linear_mps, lim.max_linear_accel_mps2)


def turn_s(angle_rad: float, lim: ModelLimits) -> float:
    """Seconds to turn in place by ``angle_rad`` (its size)."""
    return _trapezoid_s(abs(angle_rad), lim.max_angular_radps, lim.max_angular_accel_radps2)


def _turn_between(h0: float, h1: float) -> float:
    return abs((h1 - h0 + math.pi) % (2 * math.pi) - math.pi)


def segments_of(path: Sequence[Cell]) -> list[tuple[Cell, Cell]]:
    """The path's segments: runs of consecutive moves in one direction, as (first, last)."""
    out: list[tuple[Cell, Cell]] = []
    for a, b in zip(path, path[1:], strict=False):
        d = (b[0] - a[0], b[1] - a[1])
        if out:
            s0, s1 = out[-1]
            if (s1[0] - s0[0], s1[1] - s0[1]) != (0, 0) and _same_dir(s0, s1, d) and s1 == a:
                out[-1] = (s0, b)
                continue
        out.append((a, b))
    return out


def _same_dir(s0: Cell, s1: Cell, d: Cell) -> bool:
    dx, dy = s1[0] - s0[0], s1[1] - s0[1]
    n = max(abs(dx), abs(dy))
    return (dx // n, dy // n) == d


def path_s(path: Sequence[Cell], lim: ModelLimits, *, yaw0_rad: float | None = None) -> float:
    """The model time of ``path`` (cells; consecutive cells are 4- or 8-neighbours). With
    ``yaw0_rad`` the first turn, from that heading onto the path, counts too."""
    total = 0.0
    heading = yaw0_rad
    for a, b in segments_of(path):
        dx, dy = b[0] - a[0], b[1] - a[1]
        h = math.atan2(dy, dx)
        if heading is not None:
            total += turn_s(_turn_between(heading, h), lim)
        total += segment_s(math.hypot(dx, dy) * lim.cell_size_m, lim)
        heading = h
    return total


class Fastest(msgspec.Struct, frozen=True, kw_only=True):
    """A time-optimal search's answer: the path and its model time (None and inf: no
    path)."""

    path: list[Cell] | None
    time_s: float


def fastest(known: Maze, start: Cell, goals: Sequence[Cell], lim: ModelLimits, *,
            diagonal: bool = False, unknown_open: bool = False,
            yaw0_rad: float | None = None) -> Fastest:
    """The time-optimal path from ``start`` to a goal in the model, over known-open edges
    (``unknown_open``: unknown ones too: the optimistic time), diagonals through known-open
    corners with ``diagonal``. ``yaw0_rad``: the robot's heading at the start (its first
    turn counts); None: the first turn is free.

    A Dijkstra search over (cell, heading) states: standing at a cell having arrived along
    a heading, with a segment that may go on. Going on costs the cell's length at top
    speed; turning costs the turn, plus the next segment's ramp (``v / a``). Ties: the
    first found, in direction order (+x, +y, -x, -y, then the diagonals)."""
    if lim.cell_size_m < lim.linear_ramp_m:
        raise ValueError("the time model's search needs cells longer than the speed ramp")
    grid = Grid.from_maze(known, diagonal=diagonal, unknown_open=unknown_open)
    goal_set = {(int(g[0]), int(g[1])) for g in goals}
    start = (int(start[0]), int(start[1]))
    if start in goal_set:
        return Fastest(path=[start], time_s=0.0)
    v, a = lim.max_linear_mps, lim.max_linear_accel_mps2
    ramp = v / a
    straight = [lim.cell_size_m * math.hypot(*d) / v for d in DIRS]
    turns = [[turn_s(_turn_between(_ANGLE[i], _ANGLE[j]), lim) for j in range(8)]
             for i in range(8)]
    first = [0.0 if yaw0_rad is None else turn_s(_turn_between(yaw0_rad, _ANGLE[d]), lim)
             for d in range(8)]
    best: dict[tuple[Cell, int], float] = {}
    parent: dict[tuple[Cell, int], tuple[Cell, int] | None] = {}
    heap: list[tuple[float, int, Cell, int]] = []
    counter = 0
    for d, n in _moves(grid, start):
        t = first[d] + ramp + straight[d]
        if t < best.get((n, d), math.inf) - EPS_S:
            best[(n, d)] = t
            parent[(n, d)] = None
            counter += 1
            heapq.heappush(heap, (t, counter, n, d))
    done: set[tuple[Cell, int]] = set()
    while heap:
        t, _, c, h = heapq.heappop(heap)
        if (c, h) in done:
            continue
        done.add((c, h))
        if c in goal_set:
            return Fastest(path=_walk(parent, (c, h), start), time_s=t)
        for d, n in _moves(grid, c):
            cost = straight[d] if d == h else turns[h][d] + ramp + straight[d]
            if (n, d) in done or t + cost >= best.get((n, d), math.inf) - EPS_S:
                continue
            best[(n, d)] = t + cost
            parent[(n, d)] = (c, h)
            counter += 1
            heapq.heappush(heap, (t + cost, counter, n, d))
    return Fastest(path=None, time_s=math.inf)


def _moves(grid: Grid, c: Cell) -> Iterable[tuple[int, Cell]]:
    """(heading id, neighbour) of every move the grid allows from ``c``."""
    for n, _ in grid.moves(c):
        yield DIRS.index((n[0] - c[0], n[1] - c[1])), n


def _walk(parent: dict[tuple[Cell, int], tuple[Cell, int] | None], end: tuple[Cell, int],
          start: Cell) -> list[Cell]:
    path = [end[0]]
    state = parent[end]
    while state is not None:
        path.append(state[0])
        state = parent[state]
    path.append(start)
    return path[::-1]
