"""The ROS 2 type store: the standard messages of ROS 2 Jazzy (rosbags' own definitions)
plus the ``mazebot_msgs`` package, read from its ``.msg`` files in ``deploy/ros2/``.

CDR encoding and decoding go through rosbags (``serialize_cdr`` / ``deserialize_cdr``),
never by hand. The ``.msg`` files are the ones a ROS 2 user builds with colcon, so a bag or
a bridge sample decodes the same with rosbags here and with the generated code there.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mazebot.common.config import deploy_dir

#: The ROS 2 distribution whose message definitions are used (and checked against).
DISTRIBUTION = Stores.ROS2_JAZZY
PACKAGE = "mazebot_msgs"

ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
TWIST = "geometry_msgs/msg/Twist"
PATH = "nav_msgs/msg/Path"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
LOG = "rcl_interfaces/msg/Log"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
WALL_MAP = f"{PACKAGE}/msg/WallMap"
MAZE_INFO = f"{PACKAGE}/msg/MazeInfo"
PLAN_STATUS = f"{PACKAGE}/msg/PlanStatus"


def msgs_dir() -> Path:
    """The folder of the ``mazebot_msgs`` package (package.xml, CMakeLists.txt, msg/)."""
    return deploy_dir() / "ros2" / PACKAGE


def mazebot_types(folder: Path | None = None) -> dict[str, Any]:
    """The ``mazebot_msgs`` definitions parsed from their ``.msg`` files."""
    types: dict[str, Any] = {}
    for p in sorted((folder or msgs_dir()).joinpath("msg").glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"{PACKAGE}/msg/{p.stem}"))
    return types


@functools.cache
def typestore() -> Typestore:
    """Jazzy's standard messages and ``mazebot_msgs`` (built once per process)."""
    store = get_typestore(DISTRIBUTION)
    store.register(mazebot_types())
    return store


def new(typename: str, **fields: Any) -> Any:
    """A message object of ``typename`` (every field given)."""
    return typestore().types[typename](**fields)


def serialize(msg: Any) -> bytes:
    """CDR bytes of a message object (little endian, as ROS 2 publishes)."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes, typename: str) -> Any:
    """A message object from CDR bytes; raises on bytes that are not ``typename``."""
    return typestore().deserialize_cdr(data, typename)
