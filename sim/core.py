"""The simulator core: one pybullet world (DIRECT, headless) driven tick by tick, no Zenoh.

Time is the tick counter: tick k is at ``k * tick_ns`` simulation nanoseconds. A tick is
``substeps`` physics steps of ``1 / physics_hz``. Commands hold until replaced; the watchdog
stops the wheels when no command was applied for ``watchdog_s`` of simulation time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as pb

from mazebot.common.maze import Maze
from mazebot.common.messages import Event, LaserScan, Odometry

from .config import SimConfig
from .lidar import Lidar
from .robot import Pose2D, Robot, WheelOdometry
from .world import World, build_ray_world, build_world

#: Collision groups: the LIDAR's rays test WALL_GROUP only.
WALL_GROUP = 1
ROBOT_GROUP = 2
FLOOR_GROUP = 4


@dataclass
class Counters:
    ticks: int = 0
    commands: int = 0
    clamped: int = 0
    collisions: int = 0
    watchdog_stops: int = 0
    scans: int = 0


def clamp_command(linear_mps: float, angular_radps: float, *, max_linear_mps: float,
                  max_angular_radps: float) -> tuple[float, float, bool]:
    """The command limited to the robot's speeds; the flag says whether anything was cut.
    A non-finite value (it cannot come through the bus) becomes 0."""
    out = []
    cut = False
    for value, limit in ((linear_mps, max_linear_mps), (angular_radps, max_angular_radps)):
        if not math.isfinite(value):
            out.append(0.0)
            cut = True
        elif abs(value) > limit:
            out.append(math.copysign(limit, value))
            cut = True
        else:
            out.append(value)
    return out[0], out[1], cut


class Simulation:
    """A maze world with one robot. Use as a context manager or call :meth:`close`."""

    def __init__(self, maze: Maze, cfg: SimConfig) -> None:
        self.maze = maze
        self.cfg = cfg
        self.client = pb.connect(pb.DIRECT)
        #: The LIDAR's own client: the walls alone (sim.world.build_ray_world).
        self.ray_client = pb.connect(pb.DIRECT)
        self.counters = Counters()
        self.tick = 0
        self.reset()

    # ----- lifecycle ----------------------------------------------------------------------
    def reset(self) -> None:
        """A fresh world, the robot at the centre of the start cell facing +x, tick 0."""
        c = self.client
        cfg = self.cfg
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -cfg.gravity_mps2, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_hz,
                                     numSolverIterations=cfg.solver_iterations,
                                     numSubSteps=0, deterministicOverlappingPairs=1,
                                     physicsClientId=c)
        self.world: World = build_world(c, self.maze, thickness_m=cfg.wall_thickness_m,
                                        height_m=cfg.wall_height_m, wall_group=WALL_GROUP,
                                        floor_group=FLOOR_GROUP)
        x, y = self.maze.cell_center(self.maze.start)
        self.robot = Robot(c, x, y, 0.0, wheel_torque_nm=cfg.wheel_torque_nm,
                           group=ROBOT_GROUP)
        pb.resetSimulation(physicsClientId=self.ray_client)
        self.ray_walls_id = build_ray_world(self.ray_client, self.world, self.maze,
                                            height_m=cfg.wall_height_m,
                                            wall_group=WALL_GROUP)
        self.lidar = Lidar(self.ray_client, rays=cfg.lidar_rays,
                           range_min_m=cfg.lidar_range_min_m,
                           range_max_m=cfg.lidar_range_max_m,
                           noise_sigma_m=cfg.lidar_noise_sigma_m, height_m=cfg.lidar_height_m,
                           seed=cfg.seed, hit_mask=WALL_GROUP)
        self.wheel_odom = WheelOdometry(Pose2D(x, y, 0.0), self.robot.wheel_angles(),
                                        radius_error=cfg.odom_wheel_radius_error,
                                        separation_error=cfg.odom_wheel_separation_error)
        self.tick = 0
        self.counters = Counters()
        self.command = (0.0, 0.0)
        self._last_command_tick: int | None = None
        self._stopped_by_watchdog = False
        self._in_contact = False

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1
        if self.ray_client >= 0:
            pb.disconnect(physicsClientId=self.ray_client)
            self.ray_client = -1

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- time ---------------------------------------------------------------------------
    @property
    def stamp_ns(self) -> int:
        """Simulation time of the current tick, nanoseconds."""
        return self.tick * self.cfg.tick_ns

    def scan_due(self) -> bool:
        """Whether the current tick carries a scan (every ``ticks_per_scan`` ticks)."""
        return self.tick % self.cfg.ticks_per_scan == 0

    # ----- control ------------------------------------------------------------------------
    def apply_command(self, linear_mps: float, angular_radps: float) -> bool:
        """Command the body velocity (m/s, rad/s) from now on, limited to the robot's
        maxima; returns True when the command was clamped (and counts it)."""
        v, w, cut = clamp_command(linear_mps, angular_radps,
                                  max_linear_mps=self.cfg.max_linear_mps,
                                  max_angular_radps=self.cfg.max_angular_radps)
        self.counters.commands += 1
        if cut:
            self.counters.clamped += 1
        self.command = (v, w)
        self._last_command_tick = self.tick
        self._stopped_by_watchdog = False
        self.robot.set_velocity(v, w)
        return cut

    def step_tick(self) -> list[Event]:
        """Advance one tick; returns the collision events (one per contact onset)."""
        cfg = self.cfg
        self._watchdog()
        events: list[Event] = []
        dt = 1.0 / cfg.physics_hz
        # Dead reckoning only when it is what gets published: reading the wheel joints every
        # substep is a tenth of a tick's physics, and the physics does not depend on it.
        wheel = cfg.odom == "wheel"
        for _ in range(cfg.substeps):
            pb.stepSimulation(physicsClientId=self.client)
            if wheel:
                self.wheel_odom.update(self.robot.wheel_angles(), dt)
            touching = bool(pb.getContactPoints(self.robot.body_id, self.world.walls_id,
                                                physicsClientId=self.client))
            if touching and not self._in_contact:
                events.append(self._collision_event())
            self._in_contact = touching
        self.tick += 1
        self.counters.ticks += 1
        return events

    def _watchdog(self) -> None:
        last = self._last_command_tick
        if last is None or self._stopped_by_watchdog:
            return
        if (self.tick - last) * self.cfg.tick_ns >= round(self.cfg.watchdog_s * 1e9):
            self.robot.set_velocity(0.0, 0.0)
            self.command = (0.0, 0.0)
            self._stopped_by_watchdog = True
            self.counters.watchdog_stops += 1

    def _collision_event(self) -> Event:
        self.counters.collisions += 1
        p = self.robot.pose()
        cell = self.maze.cell_at(p.x_m, p.y_m)
        # The stamp is the tick being simulated (the contact happens during it).
        return Event(stamp_ns=self.stamp_ns, kind="collision", source="sim",
                     message=f"robot touched a wall at ({p.x_m:.3f}, {p.y_m:.3f}) m in cell "
                             f"{cell}", x_m=p.x_m, y_m=p.y_m, cell=cell)

    @property
    def in_contact(self) -> bool:
        return self._in_contact

    # ----- sensing ------------------------------------------------------------------------
    def true_pose(self) -> Pose2D:
        return self.robot.pose()

    def odometry(self) -> Odometry:
        """Odometry of the current tick: ground truth or wheel odometry (config ``odom``)."""
        if self.cfg.odom == "wheel":
            o = self.wheel_odom
            return Odometry(stamp_ns=self.stamp_ns, x_m=o.x_m, y_m=o.y_m, yaw_rad=o.yaw_rad,
                            v_mps=o.v_mps, w_radps=o.w_radps)
        p = self.robot.pose()
        v, w = self.robot.velocity()
        return Odometry(stamp_ns=self.stamp_ns, x_m=p.x_m, y_m=p.y_m, yaw_rad=p.yaw_rad,
                        v_mps=v, w_radps=w)

    def scan(self) -> LaserScan:
        """A LIDAR scan from the robot's true pose at the current tick."""
        p = self.robot.pose()
        self.counters.scans += 1
        return self.lidar.scan(self.stamp_ns, p.x_m, p.y_m, p.yaw_rad)
