"""N robots in one pybullet world, driven tick by tick in lockstep, no Zenoh.

The fleet counterpart of :class:`sim.core.Simulation`, built from the same pieces
(:func:`~sim.core.build_physics_world`, :func:`~sim.core.spawn_robot`,
:class:`~sim.core.RobotState`): one physics world holds every robot, each physics step is
booked for each robot as the lone robot's is, so a fleet of one steps exactly as a
``Simulation``. Robots are numbered 0..n-1 here; their names default to ``bot1``..``botN``.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from itertools import combinations
from typing import Any

import numpy as np
import pybullet as pb

from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, LaserScan, Odometry

from .config import SimConfig
from .core import (
    Counters,
    RobotState,
    TwoClients,
    build_lidar_world,
    build_physics_world,
    make_lidar,
    spawn_robot,
)
from .lidar import Lidar
from .robot import Pose2D


def check_starts(maze: Maze, starts: Sequence[Cell]) -> list[Cell]:
    """The start cells as tuples; :class:`ConfigError` for an empty list, a cell outside the
    maze or a cell given twice (one line naming the cell)."""
    if not starts:
        raise ConfigError("fleet: no start cells (one per robot)")
    cells: list[Cell] = []
    for k, s in enumerate(starts):
        try:
            if len(s) != 2:
                raise TypeError
            cell = (operator.index(s[0]), operator.index(s[1]))
        except TypeError:
            raise ConfigError(f"fleet: start cell {s!r} of robot {k} is not a pair of "
                              "integers (x, y)") from None
        if not maze.in_bounds(cell):
            raise ConfigError(f"fleet: start cell {cell} of robot {k} is outside the "
                              f"{maze.width}x{maze.height} maze")
        if cell in cells:
            raise ConfigError(f"fleet: start cell {cell} is given twice (robots "
                              f"{cells.index(cell)} and {k})")
        cells.append(cell)
    return cells


class FleetSimulation(TwoClients):
    """A maze world with ``len(starts)`` robots, each at the centre of its start cell facing
    +x. Use as a context manager or call :meth:`close`.

    Robots touch the walls and each other (a ``collision`` event per onset of a robot touching
    a wall, a ``robot_contact`` event per onset of two robots touching; ``counters[k]`` counts
    both). Their LIDARs do not see each other: rays are cast among the walls alone, as for the
    lone robot (:func:`sim.world.build_ray_world`), so a robot standing in front of another
    hides no wall from it. Robot 0's LIDAR noise is seeded with ``cfg.seed`` (as the lone
    robot's), robot k's with ``(cfg.seed, k)``.
    """

    def __init__(self, maze: Maze, cfg: SimConfig, starts: Sequence[Cell], *,
                 names: Sequence[str] | None = None) -> None:
        cells = check_starts(maze, starts)
        if names is None:
            names = [f"bot{k + 1}" for k in range(len(cells))]
        if len(names) != len(cells):
            raise ConfigError(f"fleet: {len(names)} names for {len(cells)} robots")
        if len(set(names)) != len(names):
            dup = next(n for n in names if list(names).count(n) > 1)
            raise ConfigError(f"fleet: robot name {dup!r} is given twice")
        self.maze = maze
        self.cfg = cfg
        self.names: list[str] = list(names)
        self.n = len(cells)
        self.client = pb.connect(pb.DIRECT)
        #: The LIDARs' own client: the walls alone (sim.world.build_ray_world).
        self.ray_client = pb.connect(pb.DIRECT)
        self.tick = 0
        try:
            self._build(cells)
        except BaseException:
            self.close()
            raise

    def _build(self, cells: list[Cell]) -> None:
        maze, cfg = self.maze, self.cfg
        # The order of the lone robot's reset (sim.core.Simulation.reset), robot by robot.
        self.world = build_physics_world(self.client, maze, cfg)
        spawned = [spawn_robot(self.client, maze, cell, cfg) for cell in cells]
        self.ray_walls_id = build_lidar_world(self.ray_client, self.world, maze, cfg)
        self.lidars: list[Lidar] = []
        for k in range(self.n):
            lidar = make_lidar(self.ray_client, cfg)
            if k:
                # Each robot's noise stream of its own: a scan of one does not shift another's.
                lidar.rng = np.random.default_rng([cfg.seed, k])
            self.lidars.append(lidar)
        self._bots = [RobotState(robot, start, cfg, name=name)
                      for (robot, start), name in zip(spawned, self.names, strict=True)]
        self.counters: list[Counters] = [b.counters for b in self._bots]
        self._pairs = list(combinations(range(self.n), 2))
        self._pair_contact = [False] * len(self._pairs)
        #: The last tick's events of each robot (its wall contacts, its robot contacts).
        self.events_of: list[list[Event]] = [[] for _ in range(self.n)]

    # ----- time ---------------------------------------------------------------------------
    @property
    def stamp_ns(self) -> int:
        """Simulation time of the current tick, nanoseconds."""
        return self.tick * self.cfg.tick_ns

    def scan_due(self) -> bool:
        """Whether the current tick carries scans (every ``ticks_per_scan`` ticks)."""
        return self.tick % self.cfg.ticks_per_scan == 0

    # ----- control ------------------------------------------------------------------------
    def apply_command(self, k: int, linear_mps: float, angular_radps: float) -> bool:
        """Command robot ``k``'s body velocity (m/s, rad/s) from now on, limited to the
        robot's maxima (:func:`sim.core.clamp_command`); True when clamped (counted)."""
        return self._bot(k).apply_command(linear_mps, angular_radps, tick=self.tick)

    def step_tick(self) -> list[Event]:
        """Advance one tick (``substeps`` steps of the one world, each robot's watchdog
        first); returns the events of the contact onsets, wall contacts before robot pairs
        within a physics step, both in robot order (and each robot's in
        :attr:`events_of`)."""
        cfg = self.cfg
        for bot in self._bots:
            bot.watchdog(self.tick)
        events: list[Event] = []
        self.events_of = [[] for _ in range(self.n)]
        dt = 1.0 / cfg.physics_hz
        wheel = cfg.odom == "wheel"
        walls_id = self.world.walls_id
        for _ in range(cfg.substeps):
            pb.stepSimulation(physicsClientId=self.client)
            for k, bot in enumerate(self._bots):
                if bot.after_step(walls_id, dt, wheel=wheel):
                    # The stamp is the tick being simulated (the contact happens during it).
                    ev = bot.collision_event(self.maze, self.stamp_ns)
                    events.append(ev)
                    self.events_of[k].append(ev)
            for p, (a, b) in enumerate(self._pairs):
                points = pb.getContactPoints(self._bots[a].robot.body_id,
                                             self._bots[b].robot.body_id,
                                             physicsClientId=self.client)
                touching = bool(points)
                if touching and not self._pair_contact[p]:
                    ev = self._contact_event(a, b, points[0])
                    events.append(ev)
                    self.events_of[a].append(ev)
                    self.events_of[b].append(ev)
                self._pair_contact[p] = touching
        self.tick += 1
        for bot in self._bots:
            bot.counters.ticks += 1
        return events

    def _contact_event(self, a: int, b: int, point: Sequence[Any]) -> Event:
        """The event of robots ``a`` and ``b`` starting to touch at ``point`` (one of
        ``getContactPoints``'s), counted for both."""
        for k in (a, b):
            self.counters[k].robot_contacts += 1
        # Halfway between the contact's points on either body (map frame, metres).
        on_a, on_b = point[5], point[6]
        x, y = (on_a[0] + on_b[0]) / 2.0, (on_a[1] + on_b[1]) / 2.0
        cell = self.maze.cell_at(x, y)
        return Event(stamp_ns=self.stamp_ns, kind="robot_contact", source="sim",
                     message=f"{self.names[a]} and {self.names[b]} touched at ({x:.3f}, "
                             f"{y:.3f}) m in cell {cell}", x_m=x, y_m=y, cell=cell)

    def in_contact(self, k: int) -> bool:
        """Whether robot ``k`` touches a wall after the last physics step."""
        return self._bot(k).in_contact

    # ----- sensing ------------------------------------------------------------------------
    def true_pose(self, k: int) -> Pose2D:
        return self._bot(k).robot.pose()

    def odometry(self, k: int) -> Odometry:
        """Robot ``k``'s odometry of the current tick: ground truth or wheel odometry (config
        ``odom``)."""
        return self._bot(k).odometry(self.stamp_ns)

    def scan(self, k: int) -> LaserScan:
        """A LIDAR scan from robot ``k``'s true pose at the current tick (walls only: the
        other robots are not seen)."""
        bot = self._bot(k)
        p = bot.robot.pose()
        bot.counters.scans += 1
        return self.lidars[k].scan(self.stamp_ns, p.x_m, p.y_m, p.yaw_rad)

    def _bot(self, k: int) -> RobotState:
        if not 0 <= k < self.n:
            raise IndexError(f"robot {k} of a fleet of {self.n} (robots are 0..{self.n - 1})")
        return self._bots[k]
