"""The fleet in physics: :class:`~.fleet.FleetRounds` driven by real robots (pure, no bus).

One coordinator holds the shared map and the reservations and answers every robot's tick
with that robot's :class:`~mazebot.common.messages.Plan`, which its controller follows. Why
one coordinator and not a planner per robot that merges what it hears: the reservations
must be atomic (two robots never get one cell), and one owner of them makes that a property
of the code, not of message timing over the bus; each robot's range detection, controller
and simulated body stay its own, under its own namespace (docs/fleet.md).

A **round** in physics: every live robot that was given a cell drives to that cell's
centre; once all have arrived (within ``arrive_tol_m``), what each robot's range detection
published is merged into the shared map and the next round is decided. A robot that
arrived early holds its cell's centre until then. A robot enters only a cell that was empty
when the round began (``chain=False``), so no robot ever drives into a cell another is still
turning in.

A robot that has not arrived after ``lost_after_s`` of simulated time is **lost** (killed,
stuck): :meth:`~.fleet.FleetRounds.lose` keeps its body an obstacle and the rest go on.

A wall found between a robot and the cell it was sent to, before it left its cell, sends it
back to its cell's centre (the move is taken back): no robot drives into a wall the map did
not know when the round was decided.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from mazebot.common import grid as G
from mazebot.common.maze import Maze
from mazebot.common.messages import (
    WALL,
    Cell,
    Odometry,
    Plan,
    PlanStatus,
    WallMap,
)

from .base import Planner
from .fleet import FleetResult, FleetRounds, FleetTask, round_limit

#: A trail point every this many 0.1 s ticks, at most TRAIL_MAX points per robot.
TICK_NS = 100_000_000
TRAIL_EVERY = 5
TRAIL_MAX = 20_000


@dataclass
class _Drive:
    """One robot as the coordinator follows it."""

    name: str
    cell: Cell
    #: The cell it was sent to this round (None: it holds its cell).
    going: Cell | None = None
    #: The last cell whose centre it reached.
    arrived: Cell | None = None
    #: Simulated time it was sent (for the lost rule), ns.
    sent_ns: int = 0
    #: Its range detection's map (the last version received), as a maze.
    seen: Maze | None = None
    seen_version: int = -1
    lost: bool = False
    distance_m: float = 0.0
    last_xy: tuple[float, float] | None = None
    #: Where it drove (odometry, every TRAIL_EVERY-th tick), for run.png.
    trail: list[tuple[float, float]] = field(default_factory=list)


class FleetDrive:
    """The coordinator: :meth:`tick` for each robot's odometry and latest wall map."""

    def __init__(self, maze: Maze, planners: Sequence[Planner], starts: Sequence[Cell], *,
                 task: FleetTask, names: Sequence[str] | None = None,
                 arrive_tol_m: float = 0.1, lost_after_s: float = 60.0,
                 max_rounds: int | None = None) -> None:
        self.maze_shape = maze.unknown_copy()
        self.rounds = FleetRounds(maze.unknown_copy(), planners, starts, task=task,
                                  chain=False)
        self.planner = planners[0].name
        n = len(starts)
        self.names = list(names) if names is not None else [f"bot{k + 1}" for k in range(n)]
        self.robots = [_Drive(self.names[k], c) for k, c in enumerate(starts)]
        self.arrive_tol_m = arrive_tol_m
        self.lost_after_ns = round(lost_after_s * 1e9)
        self.max_rounds = max_rounds if max_rounds is not None else round_limit(maze)
        #: "" while running, then the fleet's status ("done", "no_path", "deadlock",
        #: "round_limit").
        self.status = ""
        #: Distinct edges two robots' maps disagree on (each counted once, never resolved
        #: silently: the shared map keeps what it had).
        self.conflict_edges: set[tuple[str, int, int]] = set()
        self.retreats = 0
        #: The stamp of the tick the outcome came at.
        self.ended_ns: int | None = None

    # ----- one robot's tick ---------------------------------------------------------------
    def tick(self, k: int, odom: Odometry, seen: WallMap | None) -> Plan:
        """Robot ``k``'s plan for its odometry's tick (``seen``: its range detection's map
        of that tick, if any)."""
        r = self.robots[k]
        if self.status:
            # Over: the ticks still answered while the run stops (as many as the timing of
            # the stop lets through) change nothing in its result.
            return self._plan(k, odom)
        if seen is not None and (r.seen is None or seen.version != r.seen_version):
            # Parsed once per version: the arrival and merge rules read it every tick.
            r.seen = r.seen or self.maze_shape.copy()
            r.seen.update_from_wallmap(seen)
            r.seen_version = seen.version
        if r.last_xy is not None:
            r.distance_m += math.hypot(odom.x_m - r.last_xy[0], odom.y_m - r.last_xy[1])
        r.last_xy = (odom.x_m, odom.y_m)
        if len(r.trail) < TRAIL_MAX and (odom.stamp_ns // TICK_NS) % TRAIL_EVERY == 0:
            r.trail.append((round(odom.x_m, 3), round(odom.y_m, 3)))
        self._follow(k, odom)
        # The first round waits for every robot's first map, each next one for every robot
        # sent somewhere to get there.
        if self._all_arrived(odom.stamp_ns) and \
                all(d.seen is not None or d.lost for d in self.robots):
            self._decide(odom.stamp_ns)
            if self.status:
                self.ended_ns = odom.stamp_ns
        return self._plan(k, odom)

    def _follow(self, k: int, odom: Odometry) -> None:
        r = self.robots[k]
        if r.lost:
            return
        target = r.going if r.going is not None else r.cell
        tx, ty = self.maze_shape.cell_center(target)
        if math.hypot(odom.x_m - tx, odom.y_m - ty) <= self.arrive_tol_m:
            if r.going is not None:
                r.cell, r.going = r.going, None
            r.arrived = r.cell
        elif r.going is not None and r.seen is not None and \
                self.maze_shape.cell_at(odom.x_m, odom.y_m) == r.cell:
            # Still in its cell: a wall its own map now has on the way takes the move back.
            if r.seen.wall(r.cell, G.direction_of(r.cell, r.going)) == WALL:
                self.rounds.take_back(k, r.cell)
                r.going = None
                self.retreats += 1

    def _all_arrived(self, now_ns: int) -> bool:
        waiting = False
        for k, r in enumerate(self.robots):
            if r.lost or r.going is None:
                continue
            if now_ns - r.sent_ns > self.lost_after_ns:
                r.lost = True
                r.going = None
                # Its body is where it stopped, not in the cell it was sent to.
                if r.last_xy is not None:
                    r.cell = self.maze_shape.cell_at(*r.last_xy)
                    self.rounds.take_back(k, r.cell)
                self.rounds.lose(k)
                continue
            waiting = True
        return not waiting

    def _merge(self) -> None:
        for r in self.robots:
            if r.seen is not None and not r.lost:
                self.rounds.merge(r.seen, clashes=self.conflict_edges)

    def _decide(self, now_ns: int) -> None:
        self._merge()
        if self.rounds.rounds > self.max_rounds:
            self.status = "round_limit"
            return
        over = self.rounds.decide()
        if over is not None:
            self.status = over
            return
        for k, cell in self.rounds.entered.items():
            r = self.robots[k]
            r.going, r.sent_ns = cell, now_ns

    # ----- the answer -----------------------------------------------------------------------
    def _plan(self, k: int, odom: Odometry) -> Plan:
        r = self.robots[k]
        here = r.cell
        way = [here] if r.going is None else [here, r.going]
        nx, ny = self.maze_shape.cell_center(way[-1])
        status: PlanStatus = "exploring"
        if self.status == "done":
            status = "reached" if self.rounds.task == "reach" else "exploring"
        elif self.status == "no_path":
            status = "no_path"
        # The speed run's segment is the one cell's move (the round decides each move).
        fx, fy = self.maze_shape.cell_center(here)
        return Plan(stamp_ns=odom.stamp_ns, status=status, path=way, next_x_m=nx,
                    next_y_m=ny, planner=self.planner, cell=here,
                    arrived=r.arrived if r.arrived is not None else here,
                    phase=self.rounds.phase if self.rounds.task == "competition" else "",
                    from_x_m=fx, from_y_m=fy)

    # ----- the result -----------------------------------------------------------------------
    def result(self, *, sensing: str, optimal_moves: int | None,
               reachable_edges: int) -> FleetResult:
        return self.rounds.result(self.status or "running", planner=self.planner,
                                  sensing=sensing, optimal_moves=optimal_moves,
                                  reachable_edges=reachable_edges)

    @property
    def lost(self) -> list[str]:
        return [r.name for r in self.robots if r.lost]
