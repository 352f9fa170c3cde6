"""Waypoints and arrival: what the planner node answers for each tick (pure, no bus).

Semantics the controller and range detection rely on (docs/lockstep.md):

- ``Plan.cell`` is the cell containing the robot; the path starts there and ends in a goal.
- The planner replans when that cell changes or the wall map's version changes, and reuses
  its plan otherwise (a tick with nothing new costs no search).
- ``Plan.arrived`` is the last cell whose centre the robot reached (within ``arrive_tol_m``).
- The waypoint is the centre of the robot's cell until the robot has reached it, then the
  centre of ``path[1]``. If, while the robot is still in the same cell but past its centre,
  ``path[1]`` changes (a wall was found), the waypoint goes back to the cell's centre first:
  the robot never cuts a corner into a wall.
- Status ``reached`` once the robot has reached the centre of a goal cell (one
  ``goal_reached`` event); ``no_path`` when no goal is reachable (one ``no_path`` event, the
  waypoint stays on the robot's cell centre so the robot stops).

Positions are metres in the map frame; times are the message stamps (simulation time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, Odometry, Plan, PlanStatus, WallMap

from .base import Planner


@dataclass(frozen=True)
class TickOutput:
    """The plan for one tick and the events it raised (usually none)."""

    plan: Plan
    events: list[Event] = field(default_factory=list)


class Tracker:
    """Turns odometry and wall maps into plans, one call per tick."""

    def __init__(self, maze: Maze, planner: Planner, *, arrive_tol_m: float = 0.1,
                 source: str = "planner") -> None:
        if arrive_tol_m <= 0:
            raise ValueError(f"arrive_tol_m must be > 0, got {arrive_tol_m}")
        self.known = maze.unknown_copy()
        self.goals: tuple[Cell, ...] = tuple(maze.goals)
        self.planner = planner
        self.arrive_tol_m = arrive_tol_m
        self.source = source
        self.map_version = 0
        self._have_map = False
        self.replans = 0
        self.cell: Cell | None = None
        self.arrived: Cell | None = None
        self.path: list[Cell] | None = None
        self._planned_for: tuple[Cell, int] | None = None
        self._centre_reached = False
        self._committed: Cell | None = None
        self._goal_announced = False
        self._no_path_announced = False

    # ----- inputs ---------------------------------------------------------------------------
    def update_map(self, msg: WallMap) -> bool:
        """Take a wall map (obstacles or the latched map); returns True when it is new.
        Raises ValueError when its size is not the maze's."""
        if (msg.width, msg.height) != (self.known.width, self.known.height):
            raise ValueError(f"wall map is {msg.width}x{msg.height}, the maze is "
                             f"{self.known.width}x{self.known.height}")
        if self._have_map and msg.version == self.map_version:
            return False
        self.known.update_from_wallmap(msg)
        self.map_version = msg.version
        self._have_map = True
        self._planned_for = None
        return True

    def _robot_cell(self, x_m: float, y_m: float) -> Cell:
        cell = self.known.cell_at(x_m, y_m)
        cur, nxt = self.cell, self._committed
        if cur is not None and nxt is not None and cell != cur and cell != nxt and \
                abs(nxt[0] - cur[0]) == 1 and abs(nxt[1] - cur[1]) == 1 and \
                cell in ((nxt[0], cur[1]), (cur[0], nxt[1])):
            # A diagonal move passes the corner and may graze a side cell: still the same move.
            return cur
        return cell

    # ----- one tick -------------------------------------------------------------------------
    def step(self, odom: Odometry, *, stamp_ns: int | None = None) -> TickOutput:
        """The plan answering one tick (``stamp_ns`` defaults to the odometry's)."""
        stamp = odom.stamp_ns if stamp_ns is None else stamp_ns
        cell = self._robot_cell(odom.x_m, odom.y_m)
        if cell != self.cell:
            self.cell = cell
            self._centre_reached = False
            self._committed = None
        if self._planned_for != (cell, self.map_version):
            self.path = self.planner.plan(self.known, cell, self.goals)
            self.replans += 1
            self._planned_for = (cell, self.map_version)
            nxt = self.path[1] if self.path is not None and len(self.path) > 1 else None
            if self._committed is not None and nxt != self._committed:
                # path[1] changed after the robot left the centre: back to the centre first.
                self._centre_reached = False
                self._committed = None
        cx, cy = self.known.cell_center(cell)
        if math.hypot(odom.x_m - cx, odom.y_m - cy) <= self.arrive_tol_m:
            self._centre_reached = True
            self.arrived = cell
        if self.arrived is None:
            self.arrived = cell
        events: list[Event] = []
        waypoint = (cx, cy)
        status: PlanStatus = "exploring"
        path = self.path
        if path is None:
            status = "no_path"
            if not self._no_path_announced:
                self._no_path_announced = True
                events.append(self._event(stamp, "no_path", cell, odom,
                                          f"no path from cell {cell} to the goal "
                                          f"{_cells(self.goals)}: every route is walled off "
                                          "(the queue ran empty); stopping"))
        else:
            self._no_path_announced = False
            if cell in self.goals:
                if self._centre_reached:
                    status = "reached"
                    if not self._goal_announced:
                        self._goal_announced = True
                        events.append(self._event(stamp, "goal_reached", cell, odom,
                                                  f"goal reached at cell {cell} after "
                                                  f"{self.replans} plans"))
            elif self._centre_reached and len(path) > 1:
                self._committed = path[1]
                waypoint = self.known.cell_center(path[1])
        plan = Plan(stamp_ns=stamp, status=status, path=list(path or []),
                    next_x_m=waypoint[0], next_y_m=waypoint[1], planner=self.planner.name,
                    cell=cell, map_version=self.map_version, replans=self.replans,
                    diagonal=self.planner.diagonal, arrived=self.arrived)
        return TickOutput(plan, events)

    def _event(self, stamp: int, kind: str, cell: Cell, odom: Odometry, message: str) -> Event:
        return Event(stamp_ns=stamp, kind=kind, source=self.source,  # type: ignore[arg-type]
                     message=message, x_m=odom.x_m, y_m=odom.y_m, cell=cell)


def _cells(cells: tuple[Cell, ...]) -> str:
    return " ".join(f"({x},{y})" for x, y in cells)
