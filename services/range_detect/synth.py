"""Synthetic LIDAR: noisy 2D scans of a :class:`Maze` without the simulator.

It is product code, not a test helper, because ``mazebot bench range`` (which ships) feeds
the detector scans made here, with no simulator and no pybullet involved; the tests use it
too. The walls are :func:`mazebot.common.walls.wall_boxes`, the boxes the simulator
builds, cast exactly by :func:`mazebot.common.walls.cast_rays`. The scan follows
:class:`common.messages.LaserScan`: robot frame, ray ``i`` at ``angle_min + i * increment``
counter-clockwise from the robot's +x, the LIDAR at the robot centre (the odometry pose),
Gaussian range noise with returns clipped into [range_min, range_max], and a ray with no
return in range carrying ``range_max_m + 1`` (all as ``sim/lidar.py``). Unlike the
simulator's rays, these start at the sensor, so a wall nearer than ``range_min_m`` reads
``range_min_m``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import msgspec
import numpy as np

from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, LaserScan, Odometry
from mazebot.common.walls import cast_rays, wall_boxes

Pose = tuple[float, float, float]  # x_m, y_m, yaw_rad in the map frame


class ScanSpec(msgspec.Struct, frozen=True, kw_only=True):
    """The LIDAR and wall geometry of a synthetic scan (defaults: TurtleBot3 LDS-01)."""

    n_rays: int = 360
    angle_min_rad: float = 0.0
    range_min_m: float = 0.12
    range_max_m: float = 3.5
    noise_sigma_m: float = 0.01
    wall_thickness_m: float = 0.05
    extend_ends: bool = True

    @property
    def angle_increment_rad(self) -> float:
        return 2.0 * math.pi / self.n_rays


class ScanSynth:
    """Noisy scans of one maze (the wall boxes are built once)."""

    def __init__(self, maze: Maze, spec: ScanSpec | None = None, *,
                 rng: np.random.Generator | None = None) -> None:
        self.maze = maze
        self.spec = spec or ScanSpec()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.boxes = np.asarray(wall_boxes(maze, self.spec.wall_thickness_m,
                                           extend_ends=self.spec.extend_ends))
        self._rel = self.spec.angle_min_rad + self.spec.angle_increment_rad * np.arange(
            self.spec.n_rays)

    def ranges(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """Noisy ranges, metres; no return as ``range_max_m + 1``."""
        sp = self.spec
        true = cast_rays(self.boxes, x_m, y_m, yaw_rad + self._rel, range_max_m=sp.range_max_m)
        hit = np.isfinite(true)
        noise = self.rng.normal(0.0, sp.noise_sigma_m, true.shape) if sp.noise_sigma_m else 0.0
        # As the simulator: noisy returns stay within the valid range.
        noisy = np.clip(np.where(hit, true, 0.0) + noise, sp.range_min_m, sp.range_max_m)
        return np.where(hit, noisy, sp.range_max_m + 1.0)

    def scan(self, x_m: float, y_m: float, yaw_rad: float, *, stamp_ns: int = 0) -> LaserScan:
        sp = self.spec
        return LaserScan(stamp_ns=stamp_ns, angle_min_rad=sp.angle_min_rad,
                         angle_increment_rad=sp.angle_increment_rad,
                         range_min_m=sp.range_min_m, range_max_m=sp.range_max_m,
                         ranges_m=self.ranges(x_m, y_m, yaw_rad).tolist())


def path_poses(maze: Maze, path: Sequence[Cell], *, step_m: float = 0.05,
               turn_step_rad: float = 0.4) -> list[Pose]:
    """Poses of a robot driving ``path`` cell centre to cell centre: it turns in place at
    each centre (steps of at most ``turn_step_rad``) and drives straight in steps of at
    most ``step_m``."""
    if not path:
        return []
    x, y = maze.cell_center(path[0])
    yaw = 0.0
    if len(path) > 1:
        nx, ny = maze.cell_center(path[1])
        yaw = math.atan2(ny - y, nx - x)
    poses: list[Pose] = [(x, y, yaw)]
    for nxt in path[1:]:
        tx, ty = maze.cell_center(nxt)
        heading = math.atan2(ty - y, tx - x)
        turn = math.remainder(heading - yaw, 2 * math.pi)
        n_turn = math.ceil(abs(turn) / turn_step_rad)
        for k in range(1, n_turn + 1):
            poses.append((x, y, yaw + turn * k / n_turn))
        yaw = heading
        dist = math.hypot(tx - x, ty - y)
        n = max(1, math.ceil(dist / step_m))
        for k in range(1, n + 1):
            poses.append((x + (tx - x) * k / n, y + (ty - y) * k / n, yaw))
        x, y = tx, ty
    return poses


def drive(synth: ScanSynth, poses: Sequence[Pose], *, tick_ns: int = 100_000_000,
          first_tick: int = 0) -> Iterator[tuple[LaserScan, Odometry]]:
    """(scan, odom) pairs along ``poses``, tick k stamped ``k * tick_ns``; each odometry
    announces its scan, as the simulator's do."""
    for k, (x, y, yaw) in enumerate(poses, start=first_tick):
        stamp = k * tick_ns
        yield (synth.scan(x, y, yaw, stamp_ns=stamp),
               Odometry(stamp_ns=stamp, x_m=x, y_m=y, yaw_rad=yaw, with_scan=True))
