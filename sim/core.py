"""The simulator core: one pybullet world (DIRECT, headless) driven tick by tick, no Zenoh.

Time is the tick counter: tick k is at ``k * tick_ns`` simulation nanoseconds. A tick is
``substeps`` physics steps of ``1 / physics_hz``. Commands hold until replaced; the watchdog
stops the wheels when no command was applied for ``watchdog_s`` of simulation time.

The world's construction and one robot's bookkeeping (:class:`RobotState`) are functions and
a class of their own, which :mod:`sim.fleet` builds its N-robot world from too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Self

import pybullet as pb

from mazebot.common.maze import Maze
from mazebot.common.messages import Cell, Event, LaserScan, Odometry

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
    #: Onsets of a contact with another robot (sim.fleet; a lone robot has none).
    robot_contacts: int = 0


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


# ----- the pieces Simulation and sim.fleet.FleetSimulation share ----------------------------
def build_physics_world(client: int, maze: Maze, cfg: SimConfig) -> World:
    """Reset ``client`` to an empty world with the physics settings of ``cfg``, then build the
    floor and the walls of ``maze`` in it."""
    pb.resetSimulation(physicsClientId=client)
    pb.setGravity(0, 0, -cfg.gravity_mps2, physicsClientId=client)
    pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_hz,
                                 numSolverIterations=cfg.solver_iterations,
                                 numSubSteps=0, deterministicOverlappingPairs=1,
                                 physicsClientId=client)
    return build_world(client, maze, thickness_m=cfg.wall_thickness_m,
                       height_m=cfg.wall_height_m, wall_group=WALL_GROUP,
                       floor_group=FLOOR_GROUP)


def spawn_robot(client: int, maze: Maze, cell: Cell, cfg: SimConfig) -> tuple[Robot, Pose2D]:
    """A robot at the centre of ``cell`` facing +x, and that pose."""
    x, y = maze.cell_center(cell)
    robot = Robot(client, x, y, 0.0, wheel_torque_nm=cfg.wheel_torque_nm, group=ROBOT_GROUP)
    return robot, Pose2D(x, y, 0.0)


def build_lidar_world(ray_client: int, world: World, maze: Maze, cfg: SimConfig) -> int:
    """Reset ``ray_client`` to the walls of ``world`` alone (what the LIDAR casts against);
    returns their body id there."""
    pb.resetSimulation(physicsClientId=ray_client)
    return build_ray_world(ray_client, world, maze, height_m=cfg.wall_height_m,
                           wall_group=WALL_GROUP)


def make_lidar(ray_client: int, cfg: SimConfig) -> Lidar:
    """The LIDAR of ``cfg`` casting in ``ray_client``, its noise seeded with ``cfg.seed``."""
    return Lidar(ray_client, rays=cfg.lidar_rays, range_min_m=cfg.lidar_range_min_m,
                 range_max_m=cfg.lidar_range_max_m, noise_sigma_m=cfg.lidar_noise_sigma_m,
                 height_m=cfg.lidar_height_m, seed=cfg.seed, hit_mask=WALL_GROUP)


class RobotState:
    """One robot of a physics world and what the simulator keeps of it: the command in force,
    the watchdog, wheel odometry, wall contact and counters.

    The world's owner steps the physics and calls :meth:`after_step` for each robot after
    each physics step, so a robot behaves the same alone or in a fleet. ``name`` starts the
    collision message (``"robot"`` for the lone robot).
    """

    def __init__(self, robot: Robot, start: Pose2D, cfg: SimConfig, *, name: str) -> None:
        self.robot = robot
        self.cfg = cfg
        self.name = name
        self.wheel_odom = WheelOdometry(start, robot.wheel_angles(),
                                        radius_error=cfg.odom_wheel_radius_error,
                                        separation_error=cfg.odom_wheel_separation_error)
        self.counters = Counters()
        self.command = (0.0, 0.0)
        self.last_command_tick: int | None = None
        self.stopped_by_watchdog = False
        self.in_contact = False

    def apply_command(self, linear_mps: float, angular_radps: float, *, tick: int) -> bool:
        """Command the body velocity (m/s, rad/s) from tick ``tick`` on, limited to the
        robot's maxima; returns True when the command was clamped (and counts it)."""
        v, w, cut = clamp_command(linear_mps, angular_radps,
                                  max_linear_mps=self.cfg.max_linear_mps,
                                  max_angular_radps=self.cfg.max_angular_radps)
        self.counters.commands += 1
        if cut:
            self.counters.clamped += 1
        self.command = (v, w)
        self.last_command_tick = tick
        self.stopped_by_watchdog = False
        self.robot.set_velocity(v, w)
        return cut

    def watchdog(self, tick: int) -> None:
        """Stop the wheels when no command came for ``watchdog_s`` before tick ``tick``."""
        last = self.last_command_tick
        if last is None or self.stopped_by_watchdog:
            return
        if (tick - last) * self.cfg.tick_ns >= round(self.cfg.watchdog_s * 1e9):
            self.robot.set_velocity(0.0, 0.0)
            self.command = (0.0, 0.0)
            self.stopped_by_watchdog = True
            self.counters.watchdog_stops += 1

    def after_step(self, walls_id: int, dt_s: float, *, wheel: bool) -> bool:
        """Book one physics step of ``dt_s`` seconds: dead reckoning when ``wheel``, then the
        wall contact. True at the onset of a contact with ``walls_id``."""
        if wheel:
            self.wheel_odom.update(self.robot.wheel_angles(), dt_s)
        touching = bool(pb.getContactPoints(self.robot.body_id, walls_id,
                                            physicsClientId=self.robot.client))
        onset = touching and not self.in_contact
        self.in_contact = touching
        return onset

    def collision_event(self, maze: Maze, stamp_ns: int) -> Event:
        """The event of a wall contact onset during the tick stamped ``stamp_ns`` (counted)."""
        self.counters.collisions += 1
        p = self.robot.pose()
        cell = maze.cell_at(p.x_m, p.y_m)
        return Event(stamp_ns=stamp_ns, kind="collision", source="sim",
                     message=f"{self.name} touched a wall at ({p.x_m:.3f}, {p.y_m:.3f}) m in "
                             f"cell {cell}", x_m=p.x_m, y_m=p.y_m, cell=cell)

    def odometry(self, stamp_ns: int) -> Odometry:
        """Ground truth or wheel odometry (config ``odom``), stamped ``stamp_ns``."""
        if self.cfg.odom == "wheel":
            o = self.wheel_odom
            return Odometry(stamp_ns=stamp_ns, x_m=o.x_m, y_m=o.y_m, yaw_rad=o.yaw_rad,
                            v_mps=o.v_mps, w_radps=o.w_radps)
        p = self.robot.pose()
        v, w = self.robot.velocity()
        return Odometry(stamp_ns=stamp_ns, x_m=p.x_m, y_m=p.y_m, yaw_rad=p.yaw_rad,
                        v_mps=v, w_radps=w)


class TwoClients:
    """A world's two pybullet clients (the physics and the LIDAR's walls-only one), closed
    once; the simulators are context managers over them."""

    client: int
    ray_client: int

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1
        if self.ray_client >= 0:
            pb.disconnect(physicsClientId=self.ray_client)
            self.ray_client = -1

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Simulation(TwoClients):
    """A maze world with one robot. Use as a context manager or call :meth:`close`."""

    def __init__(self, maze: Maze, cfg: SimConfig) -> None:
        self.maze = maze
        self.cfg = cfg
        self.client = pb.connect(pb.DIRECT)
        #: The LIDAR's own client: the walls alone (sim.world.build_ray_world).
        self.ray_client = pb.connect(pb.DIRECT)
        self.tick = 0
        self.reset()

    # ----- lifecycle ----------------------------------------------------------------------
    def reset(self) -> None:
        """A fresh world, the robot at the centre of the start cell facing +x, tick 0."""
        cfg = self.cfg
        self.world: World = build_physics_world(self.client, self.maze, cfg)
        robot, start = spawn_robot(self.client, self.maze, self.maze.start, cfg)
        self.ray_walls_id = build_lidar_world(self.ray_client, self.world, self.maze, cfg)
        self.lidar = make_lidar(self.ray_client, cfg)
        self._bot = RobotState(robot, start, cfg, name="robot")
        self.tick = 0

    # ----- the robot's state (RobotState) -------------------------------------------------
    @property
    def robot(self) -> Robot:
        return self._bot.robot

    @property
    def wheel_odom(self) -> WheelOdometry:
        return self._bot.wheel_odom

    @property
    def counters(self) -> Counters:
        return self._bot.counters

    @property
    def command(self) -> tuple[float, float]:
        """The body velocity in force (m/s, rad/s), after clamping and the watchdog."""
        return self._bot.command

    @property
    def in_contact(self) -> bool:
        return self._bot.in_contact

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
        return self._bot.apply_command(linear_mps, angular_radps, tick=self.tick)

    def step_tick(self) -> list[Event]:
        """Advance one tick; returns the collision events (one per contact onset)."""
        cfg = self.cfg
        bot = self._bot
        bot.watchdog(self.tick)
        events: list[Event] = []
        dt = 1.0 / cfg.physics_hz
        # Dead reckoning only when it is what gets published: reading the wheel joints every
        # substep is a tenth of a tick's physics, and the physics does not depend on it.
        wheel = cfg.odom == "wheel"
        for _ in range(cfg.substeps):
            pb.stepSimulation(physicsClientId=self.client)
            if bot.after_step(self.world.walls_id, dt, wheel=wheel):
                # The stamp is the tick being simulated (the contact happens during it).
                events.append(bot.collision_event(self.maze, self.stamp_ns))
        self.tick += 1
        bot.counters.ticks += 1
        return events

    # ----- sensing ------------------------------------------------------------------------
    def true_pose(self) -> Pose2D:
        return self.robot.pose()

    def odometry(self) -> Odometry:
        """Odometry of the current tick: ground truth or wheel odometry (config ``odom``)."""
        return self._bot.odometry(self.stamp_ns)

    def scan(self) -> LaserScan:
        """A LIDAR scan from the robot's true pose at the current tick."""
        p = self.robot.pose()
        self.counters.scans += 1
        return self.lidar.scan(self.stamp_ns, p.x_m, p.y_m, p.yaw_rad)
