"""The robot's frame tree, defined once for every output that names frames: the Foxglove
channels of the recording and the live view (``services/recorder/foxglove.py``) and the ROS 2
bag, recorder and bridge (``services/ros2/mapping.py``).

TurtleBot3's names and shape (docs/conventions.md):

    map -> odom -> base_footprint -> base_link -> base_scan

- ``map``: the maze frame (REP-103: origin at the south-west corner of cell (0, 0)).
- ``odom``: the odometry frame. ``map -> odom`` is the identity in the simulator, whose
  odometry is the true pose; on a real robot it is the inverse of the maze's pose in ``odom``.
- ``base_footprint``: the robot on the floor; ``odom -> base_footprint`` is the odometry
  (x, y, yaw; z 0). mazebot's ``Odometry`` is that pose, in ``map``.
- ``base_link``: the wheel axle, :data:`AXLE_HEIGHT_M` above ``base_footprint`` (the URDF's
  root link, what the robot model is drawn in).
- ``base_scan``: the LIDAR, over the robot's centre, :data:`SCAN_HEIGHT_M` above the floor
  (where the simulator's rays start). Scans are drawn and exported in it.

A fleet's robots share ``map`` and each has the rest of the tree under its namespace
(:func:`robot_frame`: ``bot1/odom -> bot1/base_footprint -> ...``), so one scene holds
every robot; one robot's frames have no prefix.

Only the numbers of the fixed joints are here; ``sim/robot.py`` and ``sim.toml`` are not
imported (they would load pybullet): a test keeps them equal.
"""

from __future__ import annotations

from dataclasses import dataclass

MAP = "map"
ODOM = "odom"
BASE_FOOTPRINT = "base_footprint"
BASE_LINK = "base_link"
SCAN = "base_scan"

#: base_link's height above the floor: the wheel axle, the wheel radius (sim/robot.py).
AXLE_HEIGHT_M = 0.033
#: The LIDAR's rays' height above the floor (sim.toml ``lidar_height_m``).
SCAN_HEIGHT_M = 0.17


@dataclass(frozen=True)
class Joint:
    """A fixed transform: ``child``'s origin in ``parent``, metres (no rotation)."""

    parent: str
    child: str
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0


#: The joints below the odometry, fixed to the robot.
FIXED: tuple[Joint, ...] = (
    Joint(BASE_FOOTPRINT, BASE_LINK, z_m=AXLE_HEIGHT_M),
    Joint(BASE_LINK, SCAN, z_m=SCAN_HEIGHT_M - AXLE_HEIGHT_M),
)

#: Every edge of the tree, parent -> child, root first: ``map -> odom`` (the maze's place in
#: the odometry frame), ``odom -> base_footprint`` (the odometry), then :data:`FIXED`.
TREE: tuple[tuple[str, str], ...] = (
    (MAP, ODOM), (ODOM, BASE_FOOTPRINT), *((j.parent, j.child) for j in FIXED))

#: Every frame, root first.
FRAMES: tuple[str, ...] = (MAP, *(child for _, child in TREE))


def robot_frame(frame: str, prefix: str = "") -> str:
    """``frame`` of the robot whose frames are under ``prefix`` (a fleet's robot: its
    namespace, ``bot1/odom``). ``map``, the world's, is shared; without a prefix (one robot)
    a frame is its own name."""
    return frame if not prefix or frame == MAP else f"{prefix}/{frame}"


def robot_tree(prefix: str = "") -> tuple[tuple[str, str], ...]:
    """:data:`TREE` with the robot's frames under ``prefix`` (see :func:`robot_frame`)."""
    return tuple((robot_frame(p, prefix), robot_frame(c, prefix)) for p, c in TREE)
