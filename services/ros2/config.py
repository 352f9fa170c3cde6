"""``deploy/ros2/bridge.toml``: how the ROS 2 bridge names its keys and, in *robot* mode,
where the maze lies in the robot's odometry frame (docs/ros2.md)."""

from __future__ import annotations

from typing import Literal

import msgspec

from mazebot.common.messages import Cell
from mazebot.common.sensing import Sensing

from .mapping import Pose2D

#: Keys of the ROS 2 side: ``<key_prefix>/<ROS topic without its leading slash>``.
DEFAULT_KEY_PREFIX = "ros2"


class RobotConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The robot's ROS 2 topics and the maze it drives in."""

    odom_topic: str = "/odom"
    scan_topic: str = "/scan"
    cmd_vel_topic: str = "/cmd_vel"
    #: Commands as geometry_msgs/msg/TwistStamped (frame base_footprint) instead of Twist,
    #: for robot drivers that take the stamped form.
    cmd_vel_stamped: bool = False
    width: int = 6
    height: int = 8
    cell_size_m: float = 1.0
    start: Cell = (0, 0)
    #: Empty: the maze's default goals (the centre cells).
    goals: list[Cell] = msgspec.field(default_factory=list)
    #: The maze's origin (the south-west corner of cell (0, 0)) in the robot's odom frame.
    #: The default is a robot that booted at the centre of cell (0, 0) facing +x (east).
    maze_x_m: float = -0.5
    maze_y_m: float = -0.5
    maze_yaw_rad: float = 0.0
    #: range_detect's sensing mode for the real LIDAR.
    sensing: Sensing = "lidar"
    planner: str = "astar"

    def maze_in_odom(self) -> Pose2D:
        return Pose2D(self.maze_x_m, self.maze_y_m, self.maze_yaw_rad)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1 or not self.cell_size_m > 0:
            raise ValueError(f"maze {self.width}x{self.height} with {self.cell_size_m} m "
                             "cells: sizes must be positive")
        for name in ("odom_topic", "scan_topic", "cmd_vel_topic"):
            if not getattr(self, name).startswith("/"):
                raise ValueError(f"{name} must be an absolute ROS 2 topic name (/...)")


class BridgeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``deploy/ros2/bridge.toml``."""

    #: observe: mazebot's run as ROS 2 topics; robot: a ROS 2 robot drives the pipeline.
    mode: Literal["observe", "robot"] = "observe"
    key_prefix: str = DEFAULT_KEY_PREFIX
    #: Seconds between asks for the true maze (the simulator's queryable), observe mode.
    maze_retry_s: float = 2.0
    robot: RobotConfig = msgspec.field(default_factory=RobotConfig)

    def __post_init__(self) -> None:
        p = self.key_prefix
        if p.startswith("/") or p.endswith("/") or any(c in p for c in "*$?#"):
            raise ValueError(f"key_prefix {p!r}: a Zenoh key without leading or trailing "
                             "'/' and without wildcards")

    def key(self, ros_topic: str) -> str:
        """The Zenoh key of a ROS 2 topic, as zenoh-bridge-ros2dds spells it (the topic
        without its leading slash), under ``key_prefix``."""
        name = ros_topic.strip("/")
        return f"{self.key_prefix}/{name}" if self.key_prefix else name
