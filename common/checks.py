"""Checks of a decoded message against the world it claims to describe.

Decoding at the bus's edge already guarantees the types, the required fields, no unknown
fields, finite floats, bounded strings and lists and the payload size. What only a service
knows is checked here, before any step sees the message: positions inside the maze (plus a
margin), speeds a TurtleBot3 Burger can have (with slack for physics transients), grids the
size of the maze, cells on the grid. A message that fails is dropped and counted by the node
runtime; it never reaches a step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import msgspec

from .maze import Maze
from .messages import Event, LaserScan, Odometry, Plan, VelocityCommand, WallMap

#: TurtleBot3 Burger limits (m/s, rad/s); odometry may exceed them a little while the
#: physics settles, commands may ask for more (the simulator clamps and counts them), but a
#: value this many times over is not a robot's.
MAX_LINEAR_MPS = 0.22
MAX_ANGULAR_RADPS = 2.84
SLACK = 5.0


@dataclass(frozen=True)
class Bounds:
    """The world a service lives in; ``width`` 0 when it does not know the maze."""

    width: int = 0
    height: int = 0
    cell_size_m: float = 1.0
    margin_m: float = 0.5

    @classmethod
    def of(cls, maze: Maze) -> Bounds:
        return cls(width=maze.width, height=maze.height, cell_size_m=maze.cell_size_m)

    def inside(self, x_m: float, y_m: float) -> bool:
        if not self.width:
            return True
        m = self.margin_m
        return (-m <= x_m <= self.width * self.cell_size_m + m
                and -m <= y_m <= self.height * self.cell_size_m + m)

    def on_grid(self, cell: tuple[int, int]) -> bool:
        return not self.width or (0 <= cell[0] < self.width and 0 <= cell[1] < self.height)

    def off_grid(self, cells: Iterable[tuple[int, int]]) -> tuple[int, int] | None:
        """The first of ``cells`` off the grid, or None (all on it, or no maze known). One
        loop with the bounds at hand, not a call per cell: every plan's whole path is
        checked, every tick."""
        if not self.width:
            return None
        w, h = self.width, self.height
        for c in cells:
            if not (0 <= c[0] < w and 0 <= c[1] < h):
                return c
        return None


def problem(msg: msgspec.Struct, b: Bounds) -> str | None:
    """Why ``msg`` cannot describe this world, or None."""
    if isinstance(msg, Odometry):
        if not b.inside(msg.x_m, msg.y_m):
            return f"pose ({msg.x_m:.3g}, {msg.y_m:.3g}) m outside the maze"
        if abs(msg.v_mps) > SLACK * MAX_LINEAR_MPS or abs(msg.w_radps) > SLACK * MAX_ANGULAR_RADPS:
            return f"speed ({msg.v_mps:.3g} m/s, {msg.w_radps:.3g} rad/s) beyond the robot's"
    elif isinstance(msg, VelocityCommand):
        if (abs(msg.linear_mps) > SLACK * MAX_LINEAR_MPS
                or abs(msg.angular_radps) > SLACK * MAX_ANGULAR_RADPS):
            return (f"command ({msg.linear_mps:.3g} m/s, {msg.angular_radps:.3g} rad/s) "
                    "beyond the robot's")
    elif isinstance(msg, Plan):
        if not b.inside(msg.next_x_m, msg.next_y_m):
            return f"waypoint ({msg.next_x_m:.3g}, {msg.next_y_m:.3g}) m outside the maze"
        bad = b.off_grid((msg.cell, msg.arrived, *msg.path))
        if bad is not None:
            return f"cell {bad} off the {b.width}x{b.height} grid"
    elif isinstance(msg, WallMap):
        if b.width and (msg.width, msg.height) != (b.width, b.height):
            return f"a {msg.width}x{msg.height} map for this {b.width}x{b.height} maze"
        if b.width and not math.isclose(msg.cell_size_m, b.cell_size_m):
            return f"{msg.cell_size_m:g} m cells, the maze has {b.cell_size_m:g} m"
    elif isinstance(msg, LaserScan):
        if not (0.0 <= msg.range_min_m < msg.range_max_m <= 100.0):
            return f"range limits {msg.range_min_m:g}-{msg.range_max_m:g} m"
        if not 0.0 < abs(msg.angle_increment_rad) * len(msg.ranges_m) <= 2 * math.pi + 1e-6:
            return "rays do not fit in one turn"
    elif isinstance(msg, Event):
        if not b.inside(msg.x_m, msg.y_m) or not b.on_grid(msg.cell):
            return f"place ({msg.x_m:.3g}, {msg.y_m:.3g}) m, cell {msg.cell} outside the maze"
    return None
