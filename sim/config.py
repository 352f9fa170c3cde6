"""The simulator's typed configuration, decoded strictly from ``deploy/sim.toml``."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

Positive = Annotated[float, msgspec.Meta(gt=0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0)]

#: The largest maze side, in cells, the simulator takes. All walls are one pybullet triangle
#: mesh, and pybullet takes at most 131,072 vertices in one mesh: a 64x64 maze has at most
#: 2 * 64 * 65 = 8,320 wall edges, 8 vertices each (66,560), whatever its layout. Four times
#: the side of a classic 16x16 micromouse maze (docs/lifecycle.md).
MAX_MAZE_SIDE = 64


def check_maze_size(width: int, height: int, *, source: str) -> None:
    """Refuse a maze above :data:`MAX_MAZE_SIDE`, naming ``source`` and the limit."""
    if width > MAX_MAZE_SIDE or height > MAX_MAZE_SIDE:
        from mazebot.common.errors import ConfigError

        raise ConfigError(f"{source}: a {width}x{height} maze is above the simulator's limit "
                          f"of {MAX_MAZE_SIDE}x{MAX_MAZE_SIDE} cells")


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Everything the simulator needs besides the maze. Lengths in metres, times in seconds.

    Walls are boxes ``wall_thickness_m`` thick, centred on the cell edges, extended by half
    their thickness at both ends so corners are closed: the free distance between the two
    walls of a 1 m cell is ``cell_size - wall_thickness_m``.
    """

    mode: Literal["lockstep", "realtime"] = "lockstep"
    tick_s: Positive = 0.1
    scan_hz: Positive = 10.0
    odom: Literal["truth", "wheel"] = "truth"
    seed: int = 0
    resend_s: Positive = 1.0
    await_services: list[str] = msgspec.field(default_factory=list)
    await_timeout_s: Positive = 30.0
    #: Lockstep: step past tick k only once the recorder has acknowledged a tick at most this
    #: much simulated time older (0: do not wait for the recorder).
    recorder_lag_s: NonNegative = 0.0
    #: Stop stepping at this simulated time, and say so (0: no limit).
    max_sim_s: NonNegative = 0.0
    # physics
    physics_hz: Positive = 120.0
    solver_iterations: Annotated[int, msgspec.Meta(ge=1)] = 10
    gravity_mps2: Positive = 9.81
    # world
    wall_thickness_m: Positive = 0.05
    wall_height_m: Positive = 0.2
    # robot (TurtleBot3 Burger)
    max_linear_mps: Positive = 0.22
    max_angular_radps: Positive = 2.84
    wheel_torque_nm: Positive = 1.5
    watchdog_s: Positive = 0.5
    # wheel odometry calibration errors (fractions; 0 = only the slip drift of the physics)
    odom_wheel_radius_error: float = 0.0
    odom_wheel_separation_error: float = 0.0
    # LIDAR (LDS-01)
    lidar_rays: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 360
    lidar_range_min_m: Positive = 0.12
    lidar_range_max_m: Positive = 3.5
    lidar_noise_sigma_m: NonNegative = 0.01
    lidar_height_m: Positive = 0.17

    def __post_init__(self) -> None:
        if self.lidar_range_min_m >= self.lidar_range_max_m:
            raise ValueError("lidar_range_min_m must be below lidar_range_max_m")
        if self.lidar_height_m >= self.wall_height_m:
            raise ValueError("lidar_height_m must be below wall_height_m or no ray hits a wall")
        substeps = self.tick_s * self.physics_hz
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(f"tick_s * physics_hz must be a whole number of substeps, "
                             f"got {substeps}")
        ticks_per_scan = 1.0 / (self.scan_hz * self.tick_s)
        if abs(ticks_per_scan - round(ticks_per_scan)) > 1e-6 or round(ticks_per_scan) < 1:
            raise ValueError(f"scan_hz must divide the tick rate {1 / self.tick_s:g} Hz, "
                             f"got {self.scan_hz}")

    @property
    def tick_ns(self) -> int:
        return round(self.tick_s * 1e9)

    @property
    def substeps(self) -> int:
        return round(self.tick_s * self.physics_hz)

    @property
    def ticks_per_scan(self) -> int:
        return round(1.0 / (self.scan_hz * self.tick_s))
