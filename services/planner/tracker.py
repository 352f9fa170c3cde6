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

Competition task (a :class:`~.competition.Competition` given as ``mission``): the path
comes from the mission's current phase; each time the robot reaches a cell centre the mission
may change phase, which is one ``phase`` event (``Plan.phase`` says the phase). ``reached``
and ``goal_reached`` come only at the end of the speed run. In the speed run the waypoints are
the path's corners: ``from_x_m, from_y_m`` is the start of the segment being driven and the
waypoint its end, handed on when the robot is within ``corner_tol_m`` of it (the controller
follows the segment with a motion profile and stops there).

Positions are metres in the map frame; times are the message stamps (simulation time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mazebot.common import grid as G
from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, Cell, Event, Odometry, Plan, PlanStatus, WallMap

from .base import Planner
from .competition import Competition, segments


@dataclass(frozen=True)
class TickOutput:
    """The plan for one tick and the events it raised (usually none)."""

    plan: Plan
    events: list[Event] = field(default_factory=list)


class Tracker:
    """Turns odometry and wall maps into plans, one call per tick."""

    def __init__(self, maze: Maze, planner: Planner, *, arrive_tol_m: float = 0.1,
                 source: str = "planner", mission: Competition | None = None,
                 corner_tol_m: float = 0.05) -> None:
        if arrive_tol_m <= 0:
            raise ValueError(f"arrive_tol_m must be > 0, got {arrive_tol_m}")
        if corner_tol_m <= 0:
            raise ValueError(f"corner_tol_m must be > 0, got {corner_tol_m}")
        self.mission = mission
        self.corner_tol_m = corner_tol_m
        self._corners: list[Cell] = []
        self._corner = 0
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
        if self.mission is not None:
            return self._mission_step(odom, stamp, cell)
        if self._planned_for != (cell, self.map_version):
            self._adopt(cell, self.planner.plan(self.known, cell, self.goals))
        cx, cy = self._arrive(odom, cell)
        events: list[Event] = []
        waypoint = (cx, cy)
        status: PlanStatus = "exploring"
        path = self.path
        if path is None:
            status = "no_path"
            events += self._no_path(stamp, cell, odom,
                                    f"to the goal {_cells(self.goals)}: every route is "
                                    "walled off (the queue ran empty); stopping")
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
                    diagonal=self.planner.diagonal, arrived=self.arrived or cell)
        return TickOutput(plan, events)

    def _adopt(self, cell: Cell, path: list[Cell] | None) -> None:
        """Take a path just planned from ``cell``."""
        self.path = path
        self.replans += 1
        self._planned_for = (cell, self.map_version)
        nxt = path[1] if path is not None and len(path) > 1 else None
        if self._committed is not None and nxt != self._committed:
            # path[1] changed after the robot left the centre: back to the centre first.
            self._centre_reached = False
            self._committed = None

    def _arrive(self, odom: Odometry, cell: Cell) -> tuple[float, float]:
        """Note the robot reaching its cell's centre; the centre (map frame, m)."""
        cx, cy = self.known.cell_center(cell)
        if math.hypot(odom.x_m - cx, odom.y_m - cy) <= self.arrive_tol_m:
            self._centre_reached = True
            self.arrived = cell
        if self.arrived is None:
            self.arrived = cell
        return cx, cy

    def _replan(self, cell: Cell) -> None:
        assert self.mission is not None
        self._adopt(cell, self.mission.plan(self.known, cell))

    def _mission_step(self, odom: Odometry, stamp: int, cell: Cell) -> TickOutput:
        """One tick of the competition task (see the module doc)."""
        m = self.mission
        assert m is not None
        events: list[Event] = []
        changes = len(m.changes)
        cx, cy = self._arrive(odom, cell)
        if m.phase == "speed_run":
            return self._speed_step(odom, stamp, cell, changes)
        if self._planned_for != (cell, self.map_version):
            self._replan(cell)
        if self._centre_reached and m.arrive(self.known, cell):
            self._replan(cell)
        if m.phase == "speed_run":
            self._corners = segments(m.speed_path)
            self._corner = 1
            return self._speed_step(odom, stamp, cell, changes)
        events += self._phase_events(stamp, cell, odom, changes)
        waypoint = (cx, cy)
        status: PlanStatus = "exploring"
        path = self.path
        if path is None:
            status = "no_path"
            events += self._no_path(stamp, cell, odom, f"in phase {m.phase}: every route is "
                                    "walled off; stopping")
        else:
            self._no_path_announced = False
            far = self._known_straight(path) if m.objective == "time" else None
            if far is not None:
                waypoint = self.known.cell_center(far)
                if len(path) > 1:
                    self._committed = path[1]
            elif self._centre_reached and len(path) > 1:
                self._committed = path[1]
                waypoint = self.known.cell_center(path[1])
        plan = Plan(stamp_ns=stamp, status=status, path=list(path or []),
                    next_x_m=waypoint[0], next_y_m=waypoint[1], planner=self.planner.name,
                    cell=cell, map_version=self.map_version, replans=self.replans,
                    diagonal=self.planner.diagonal, arrived=self.arrived or cell, phase=m.phase,
                    from_x_m=cx, from_y_m=cy)
        return TickOutput(plan, events)

    def _known_straight(self, path: list[Cell]) -> Cell | None:
        """With the time objective, off the speed run: the far end of the straight ahead
        over known-open edges, when the robot is already driving along it (it came into
        its cell from the cell behind, or has reached its cell's centre), so it drives
        through the cells' centres at full speed instead of slowing at each; None when the
        next move turns, or crosses an edge not known open (then cell by cell as ever).
        The robot still passes each centre within the arrival tolerance: arrivals, sensing
        and replanning happen per cell as before."""
        if len(path) < 2:
            return None
        d = (path[1][0] - path[0][0], path[1][1] - path[0][1])
        if abs(d[0]) + abs(d[1]) != 1:
            return None
        came = self.arrived
        behind = (path[0][0] - d[0], path[0][1] - d[1])
        if not self._centre_reached and came != behind:
            return None
        end = path[0]
        for a, b in zip(path, path[1:], strict=False):
            if (b[0] - a[0], b[1] - a[1]) != d or \
                    self.known.wall(a, G.direction_of(a, b)) != OPEN:
                break
            end = b
        return end if end != path[0] else None

    def _speed_step(self, odom: Odometry, stamp: int, cell: Cell, changes: int) -> TickOutput:
        m = self.mission
        assert m is not None
        corners = self._corners
        events: list[Event] = []
        status: PlanStatus = "exploring"
        if len(corners) < 2:
            # start == goal, or no known-open path (cannot happen once proven)
            if cell in self.goals:
                m.arrive(self.known, cell)
            status = "reached" if m.done else "no_path"
        else:
            k = min(self._corner, len(corners) - 1)
            ex, ey = self.known.cell_center(corners[k])
            d = math.hypot(odom.x_m - ex, odom.y_m - ey)
            # Hand on once the robot has stopped there (it turns in place next), or is on it.
            if d <= self.corner_tol_m and (abs(odom.v_mps) < 0.05 or d < 0.015):
                self.arrived = corners[k]
                if k == len(corners) - 1:
                    m.arrive(self.known, corners[k])
                else:
                    self._corner = k = k + 1
            if m.done:
                status = "reached"
        events += self._phase_events(stamp, cell, odom, changes)
        k = min(self._corner, max(len(corners) - 1, 0))
        if status == "exploring":
            tx, ty = self.known.cell_center(corners[k])
            fx, fy = self.known.cell_center(corners[k - 1])
        else:
            tx, ty = fx, fy = self.known.cell_center(self.arrived or cell)
        if status == "reached" and not self._goal_announced:
            self._goal_announced = True
            events.append(self._event(stamp, "goal_reached", cell, odom,
                                      f"goal reached at cell {cell} at the end of the speed "
                                      f"run ({len(m.speed_path) - 1} moves) after "
                                      f"{self.replans} plans"))
        path = m.speed_path[m.speed_path.index(cell):] if cell in m.speed_path else \
            list(m.speed_path)
        plan = Plan(stamp_ns=stamp, status=status, path=path, next_x_m=tx, next_y_m=ty,
                    planner=self.planner.name, cell=cell, map_version=self.map_version,
                    replans=self.replans, diagonal=self.planner.diagonal,
                    arrived=self.arrived or cell, phase=m.phase, from_x_m=fx, from_y_m=fy)
        return TickOutput(plan, events)

    def _phase_events(self, stamp: int, cell: Cell, odom: Odometry,
                      since: int) -> list[Event]:
        assert self.mission is not None
        out = []
        for phase, at in self.mission.changes[since:]:
            if phase == "done":
                continue
            out.append(self._event(stamp, "phase", at, odom,
                                   f"phase {phase} at cell {at} (t={stamp / 1e9:.1f}s)"))
        return out

    def _no_path(self, stamp: int, cell: Cell, odom: Odometry, why: str) -> list[Event]:
        """The no_path event, once each time the last path is lost."""
        if self._no_path_announced:
            return []
        self._no_path_announced = True
        return [self._event(stamp, "no_path", cell, odom, f"no path from cell {cell} {why}")]

    def _event(self, stamp: int, kind: str, cell: Cell, odom: Odometry, message: str) -> Event:
        return Event(stamp_ns=stamp, kind=kind, source=self.source,  # type: ignore[arg-type]
                     message=message, x_m=odom.x_m, y_m=odom.y_m, cell=cell)


def _cells(cells: tuple[Cell, ...]) -> str:
    return " ".join(f"({x},{y})" for x, y in cells)
