"""mazebot messages <-> ROS 2 messages: the one mapping the bag export, the rosbag2
recorder and the bridge share (docs/ros2.md has the table).

Frames: the tree of :mod:`mazebot.common.frames`, TurtleBot3's, ``map -> odom ->
base_footprint -> base_link -> base_scan``, which the Foxglove channels use too. ``odom`` is
placed in ``map`` by :class:`Pose2D` ``maze_in_odom`` (the pose of the maze's origin in
``odom``; identity in the simulator, where odometry is the true pose). Odometry goes out in
``odom`` with child ``base_footprint``; a scan in ``base_scan``; plans, walls and maps in
``map``; the fixed joints (base_footprint -> base_link -> base_scan) on ``/tf_static``.

Units are SI both sides. Stamps: ``stamp_ns`` is split into ``sec`` / ``nanosec`` (the
simulation time in a recorded run, so a bag starts at t = 0). Covariances are left at 0
(unknown, not "exact": nothing downstream reads them). No return on a ray, in mazebot a
range above ``range_max_m``, is ``+inf`` in ROS (REP-117); coming back, a range that is not
finite or lies outside ``[range_min, range_max]`` is mazebot's "no return",
``range_max_m + 1`` (the TurtleBot3's LDS-01 reports 0.0 for one).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from mazebot.common import frames as F
from mazebot.common.messages import (
    WALL,
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
)

from . import types as R
from .types import new

MAP = F.MAP
ODOM = F.ODOM
BASE = F.BASE_FOOTPRINT
SCAN = F.SCAN

WALL_HEIGHT_M = 0.25
WALL_THICKNESS_M = 0.04

#: rcl_interfaces/msg/Log levels by event kind.
LOG_LEVELS = {"collision": 40, "error": 40, "no_path": 30, "timeout": 30,
              "goal_reached": 20, "info": 20}


@dataclass(frozen=True)
class Pose2D:
    """A planar pose: a frame's origin and heading in its parent frame."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def apply(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A pose given in this frame, expressed in the parent frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return (self.x_m + c * x - s * y, self.y_m + s * x + c * y,
                _wrap(self.yaw_rad + yaw))

    def inverse(self) -> Pose2D:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Pose2D(-(c * self.x_m + s * self.y_m), s * self.x_m - c * self.y_m,
                      _wrap(-self.yaw_rad))


#: The maze frame is the odometry frame (the simulator: odometry is the true pose).
IDENTITY = Pose2D()


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class Topics:
    """The ROS 2 topic names of one robot namespace."""

    namespace: str = "bot"

    def name(self, suffix: str) -> str:
        return f"/{self.namespace}/{suffix}" if self.namespace else f"/{suffix}"

    @property
    def odom(self) -> str:
        return self.name("odom")

    @property
    def scan(self) -> str:
        return self.name("scan")

    @property
    def cmd_vel(self) -> str:
        return self.name("cmd_vel")

    @property
    def plan(self) -> str:
        return self.name("plan")

    @property
    def plan_status(self) -> str:
        return self.name("plan_status")

    @property
    def wall_map(self) -> str:
        return self.name("wall_map")

    @property
    def walls(self) -> str:
        return self.name("walls")

    @property
    def maze(self) -> str:
        return self.name("maze")

    tf = "/tf"
    tf_static = "/tf_static"
    rosout = "/rosout"

    def types(self) -> dict[str, str]:
        """Every topic the mapping writes -> its ROS 2 type."""
        return {self.odom: R.ODOMETRY, self.scan: R.LASER_SCAN, self.cmd_vel: R.TWIST,
                self.plan: R.PATH, self.plan_status: R.PLAN_STATUS,
                self.wall_map: R.WALL_MAP, self.walls: R.MARKER_ARRAY,
                self.maze: R.MAZE_INFO, self.tf: R.TF_MESSAGE,
                self.tf_static: R.TF_MESSAGE, self.rosout: R.LOG}


@dataclass(frozen=True)
class RosMessage:
    """One ROS 2 message to write or publish: topic, type, time (ns) and the object."""

    topic: str
    typename: str
    stamp_ns: int
    msg: Any

    def cdr(self) -> bytes:
        return R.serialize(self.msg)


# ----- the pieces ------------------------------------------------------------------------
def time_msg(stamp_ns: int) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return new("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)


def stamp_of(t: Any) -> int:
    """Nanoseconds of a builtin_interfaces/msg/Time."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    return new("std_msgs/msg/Header", stamp=time_msg(stamp_ns), frame_id=frame_id)


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return new("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def point(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return new("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z))


def quaternion(yaw_rad: float = 0.0) -> Any:
    return new("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(yaw_rad / 2),
               w=math.cos(yaw_rad / 2))


def yaw_of(q: Any) -> float:
    """The heading of a quaternion (rotation about z; roll and pitch ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose(x: float, y: float, yaw: float, z: float = 0.0) -> Any:
    return new("geometry_msgs/msg/Pose", position=point(x, y, z), orientation=quaternion(yaw))


def transform(stamp_ns: int, parent: str, child: str, p: Pose2D, z: float = 0.0) -> Any:
    return new("geometry_msgs/msg/TransformStamped", header=header(stamp_ns, parent),
               child_frame_id=child, transform=new(
                   "geometry_msgs/msg/Transform", translation=vector3(p.x_m, p.y_m, z),
                   rotation=quaternion(p.yaw_rad)))


def cell_msg(c: Sequence[int]) -> Any:
    return new("mazebot_msgs/msg/Cell", x=int(c[0]), y=int(c[1]))


def _cov() -> np.ndarray:
    return np.zeros(36, dtype=np.float64)


# ----- mazebot -> ROS 2 ------------------------------------------------------------------
def odometry(m: Odometry, *, maze_in_odom: Pose2D = IDENTITY) -> Any:
    """nav_msgs/msg/Odometry: the pose of base_footprint in odom, the body-frame twist."""
    x, y, yaw = maze_in_odom.apply(m.x_m, m.y_m, m.yaw_rad)
    return new(R.ODOMETRY, header=header(m.stamp_ns, ODOM), child_frame_id=BASE,
               pose=new("geometry_msgs/msg/PoseWithCovariance", pose=pose(x, y, yaw),
                        covariance=_cov()),
               twist=new("geometry_msgs/msg/TwistWithCovariance",
                         twist=twist_of(m.v_mps, m.w_radps), covariance=_cov()))


def twist_of(linear_mps: float, angular_radps: float) -> Any:
    return new(R.TWIST, linear=vector3(linear_mps), angular=vector3(z=angular_radps))


def twist(m: VelocityCommand) -> Any:
    """geometry_msgs/msg/Twist (body frame; the controller's errors are not carried)."""
    return twist_of(m.linear_mps, m.angular_radps)


def laser_scan(m: LaserScan) -> Any:
    """sensor_msgs/msg/LaserScan in base_scan; no return is +inf (REP-117)."""
    r = np.asarray(m.ranges_m, dtype=np.float64)
    r = np.where(r > m.range_max_m, np.inf, r).astype(np.float32)
    n = len(m.ranges_m)
    return new(R.LASER_SCAN, header=header(m.stamp_ns, SCAN),
               angle_min=float(m.angle_min_rad),
               angle_max=float(m.angle_min_rad + max(n - 1, 0) * m.angle_increment_rad),
               angle_increment=float(m.angle_increment_rad), time_increment=0.0,
               scan_time=0.0, range_min=float(m.range_min_m), range_max=float(m.range_max_m),
               ranges=r, intensities=np.zeros(0, dtype=np.float32))


def path(m: Plan, *, cell_size_m: float) -> Any:
    """nav_msgs/msg/Path: the planned cells' centres in map, heading along the path."""
    s = cell_size_m
    pts = [((c[0] + 0.5) * s, (c[1] + 0.5) * s) for c in m.path]
    poses = []
    for k, (x, y) in enumerate(pts):
        nx, ny = pts[k + 1] if k + 1 < len(pts) else (x, y)
        prev = pts[k - 1] if k > 0 else (x, y)
        yaw = math.atan2(ny - y, nx - x) if (nx, ny) != (x, y) else \
            math.atan2(y - prev[1], x - prev[0])
        poses.append(new("geometry_msgs/msg/PoseStamped", header=header(m.stamp_ns, MAP),
                         pose=pose(x, y, yaw)))
    return new(R.PATH, header=header(m.stamp_ns, MAP), poses=poses)


#: Where each field of a ``Plan`` goes in ``mazebot_msgs/msg/PlanStatus`` (a test keeps this
#: equal to both types' fields): the stamp in the header, each waypoint's two coordinates in
#: one ``geometry_msgs/msg/Point``, the rest under its own name.
PLAN_STATUS_FIELDS: dict[str, str] = {
    "stamp_ns": "header", "status": "status", "path": "path", "next_x_m": "next_waypoint",
    "next_y_m": "next_waypoint", "planner": "planner", "cell": "cell",
    "map_version": "map_version", "replans": "replans", "diagonal": "diagonal",
    "arrived": "arrived", "phase": "phase", "from_x_m": "from_waypoint",
    "from_y_m": "from_waypoint"}


def plan_status(m: Plan) -> Any:
    """mazebot_msgs/msg/PlanStatus: every field of the plan (:data:`PLAN_STATUS_FIELDS`)."""
    return new(R.PLAN_STATUS, header=header(m.stamp_ns, MAP), status=m.status,
               path=[cell_msg(c) for c in m.path],
               next_waypoint=point(m.next_x_m, m.next_y_m), planner=m.planner,
               cell=cell_msg(m.cell), map_version=int(m.map_version),
               replans=int(m.replans), diagonal=bool(m.diagonal), arrived=cell_msg(m.arrived),
               phase=m.phase, from_waypoint=point(m.from_x_m, m.from_y_m))


def wall_map(m: WallMap) -> Any:
    return new(R.WALL_MAP, header=header(m.stamp_ns, MAP), width=m.width, height=m.height,
               cell_size_m=float(m.cell_size_m), version=int(m.version),
               h_walls=np.asarray(m.h_walls, dtype=np.int8),
               v_walls=np.asarray(m.v_walls, dtype=np.int8), sensing=m.sensing)


def maze_info(m: MazeInfo) -> Any:
    return new(R.MAZE_INFO, header=header(m.stamp_ns, MAP), name=m.name, width=m.width,
               height=m.height, cell_size_m=float(m.cell_size_m),
               h_walls=np.asarray(m.h_walls, dtype=np.int8),
               v_walls=np.asarray(m.v_walls, dtype=np.int8), start=cell_msg(m.start),
               goals=[cell_msg(g) for g in m.goals])


def log(m: Event) -> Any:
    """rcl_interfaces/msg/Log: an event as a /rosout line (level by kind, name the source)."""
    text = f"{m.kind}: {m.message}"
    if m.kind != "info":
        text += f" at ({m.x_m:.2f}, {m.y_m:.2f}) m, cell {tuple(m.cell)}"
    return new(R.LOG, stamp=time_msg(m.stamp_ns), level=LOG_LEVELS.get(m.kind, 20),
               name=m.source, msg=text, file="", function="", line=0)


_COLORS = {"walls": (0.15, 0.35, 0.85, 1.0), "maze": (0.6, 0.6, 0.6, 0.35)}


def _marker(stamp_ns: int, ns: str, mid: int, cubes: list[tuple[float, float]],
            size: tuple[float, float, float]) -> Any:
    r, g, b, a = _COLORS[ns]
    return new(
        "visualization_msgs/msg/Marker", header=header(stamp_ns, MAP), ns=ns, id=mid,
        type=6, action=0 if cubes else 2,  # CUBE_LIST; DELETE when there is nothing to draw
        pose=pose(0.0, 0.0, 0.0), scale=vector3(*size),
        color=new("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=a),
        lifetime=new("builtin_interfaces/msg/Duration", sec=0, nanosec=0),
        frame_locked=False, points=[point(x, y, WALL_HEIGHT_M / 2) for x, y in cubes],
        colors=[], texture_resource="",
        texture=new("sensor_msgs/msg/CompressedImage", header=header(stamp_ns, MAP),
                    format="", data=np.zeros(0, dtype=np.uint8)),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=new("visualization_msgs/msg/MeshFile", filename="",
                      data=np.zeros(0, dtype=np.uint8)),
        mesh_use_embedded_materials=False)


def wall_markers(stamp_ns: int, *, width: int, height: int, cell_size_m: float,
                 h_walls: Sequence[int], v_walls: Sequence[int], ns: str = "walls") -> list[Any]:
    """Two CUBE_LIST markers (horizontal walls id 0, vertical id 1) of the edges that are
    walls, centred on the cell edges as the simulator builds them."""
    s, th, hz = cell_size_m, WALL_THICKNESS_M, WALL_HEIGHT_M
    hs = [((i + 0.5) * s, j * s) for j in range(height + 1) for i in range(width)
          if h_walls[j * width + i] == WALL]
    vs = [(i * s, (j + 0.5) * s) for j in range(height) for i in range(width + 1)
          if v_walls[j * (width + 1) + i] == WALL]
    return [_marker(stamp_ns, ns, 0, hs, (s + th, th, hz)),
            _marker(stamp_ns, ns, 1, vs, (th, s + th, hz))]


# ----- ROS 2 -> mazebot ------------------------------------------------------------------
def from_odometry(o: Any, *, maze_in_odom: Pose2D = IDENTITY,
                  stamp_ns: int | None = None) -> Odometry:
    """A nav_msgs/msg/Odometry (pose in odom) as mazebot's Odometry (pose in map)."""
    p = o.pose.pose
    x, y, yaw = maze_in_odom.inverse().apply(p.position.x, p.position.y,
                                             yaw_of(p.orientation))
    t = o.twist.twist
    return Odometry(stamp_ns=stamp_of(o.header.stamp) if stamp_ns is None else stamp_ns,
                    x_m=x, y_m=y, yaw_rad=yaw, v_mps=float(t.linear.x),
                    w_radps=float(t.angular.z))


def from_laser_scan(s: Any, *, stamp_ns: int | None = None) -> LaserScan:
    """A sensor_msgs/msg/LaserScan as mazebot's: anything but a return in range (inf, NaN,
    0.0 from an LDS-01) becomes mazebot's "no return", ``range_max + 1``."""
    rmin, rmax = float(s.range_min), float(s.range_max)
    r = np.asarray(s.ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r >= rmin) & (r <= rmax)
    ranges = np.where(ok, r, rmax + 1.0)
    return LaserScan(stamp_ns=stamp_of(s.header.stamp) if stamp_ns is None else stamp_ns,
                     angle_min_rad=float(s.angle_min),
                     angle_increment_rad=float(s.angle_increment), range_min_m=rmin,
                     range_max_m=rmax, ranges_m=ranges.tolist())


def from_twist(t: Any, *, stamp_ns: int) -> VelocityCommand:
    """A geometry_msgs/msg/Twist (which has no stamp) as a command stamped ``stamp_ns``."""
    return VelocityCommand(stamp_ns=stamp_ns, linear_mps=float(t.linear.x),
                           angular_radps=float(t.angular.z))


# ----- a stream of mazebot messages -> ROS 2 messages ------------------------------------
class Converter:
    """Turns mazebot messages, in recording order, into the ROS 2 messages of the mapping.

    One per stream (it remembers the cell size, the true maze and the last map version for
    the wall markers). ``static_on_tf``: put the fixed transforms (map -> odom and the
    robot's joints, :meth:`static_transforms`) in each odometry's /tf message too, for
    listeners that cannot get /tf_static late (the bridge has no transient-local history).
    """

    def __init__(self, *, namespace: str = "bot", maze_in_odom: Pose2D = IDENTITY,
                 cell_size_m: float = 1.0, static_on_tf: bool = False) -> None:
        self.topics = Topics(namespace)
        self.maze_in_odom = maze_in_odom
        self.cell_size_m = cell_size_m
        self.static_on_tf = static_on_tf
        self.truth: MazeInfo | None = None
        self._map_version: int | None = None
        self._last_map: WallMap | None = None

    def static_transforms(self, stamp_ns: int = 0) -> list[Any]:
        """map -> odom, then the robot's fixed joints (base_footprint -> base_link ->
        base_scan, :data:`mazebot.common.frames.FIXED`)."""
        return [transform(stamp_ns, MAP, ODOM, self.maze_in_odom.inverse()),
                *(transform(stamp_ns, j.parent, j.child, Pose2D(j.x_m, j.y_m), z=j.z_m)
                  for j in F.FIXED)]

    def tf_static(self, stamp_ns: int = 0) -> RosMessage:
        return RosMessage(Topics.tf_static, R.TF_MESSAGE, stamp_ns,
                          new(R.TF_MESSAGE, transforms=self.static_transforms(stamp_ns)))

    def map_to_odom(self, stamp_ns: int) -> RosMessage:
        """/tf with map -> odom alone (a real robot publishes odom -> base_footprint)."""
        return RosMessage(Topics.tf, R.TF_MESSAGE, stamp_ns, new(R.TF_MESSAGE, transforms=[
            transform(stamp_ns, MAP, ODOM, self.maze_in_odom.inverse())]))

    def convert(self, m: msgspec.Struct) -> list[RosMessage]:
        t = self.topics
        if isinstance(m, Odometry):
            x, y, yaw = self.maze_in_odom.apply(m.x_m, m.y_m, m.yaw_rad)
            tfs = [transform(m.stamp_ns, ODOM, BASE, Pose2D(x, y, yaw))]
            if self.static_on_tf:
                tfs += self.static_transforms(m.stamp_ns)
            return [RosMessage(t.odom, R.ODOMETRY, m.stamp_ns,
                               odometry(m, maze_in_odom=self.maze_in_odom)),
                    RosMessage(t.tf, R.TF_MESSAGE, m.stamp_ns,
                               new(R.TF_MESSAGE, transforms=tfs))]
        if isinstance(m, LaserScan):
            return [RosMessage(t.scan, R.LASER_SCAN, m.stamp_ns, laser_scan(m))]
        if isinstance(m, VelocityCommand):
            return [RosMessage(t.cmd_vel, R.TWIST, m.stamp_ns, twist(m))]
        if isinstance(m, Plan):
            return [RosMessage(t.plan, R.PATH, m.stamp_ns,
                               path(m, cell_size_m=self.cell_size_m)),
                    RosMessage(t.plan_status, R.PLAN_STATUS, m.stamp_ns, plan_status(m))]
        if isinstance(m, WallMap):
            self.cell_size_m = m.cell_size_m
            out = [RosMessage(t.wall_map, R.WALL_MAP, m.stamp_ns, wall_map(m))]
            if m.version != self._map_version:
                self._map_version = m.version
                self._last_map = m
                out.append(self._walls(m.stamp_ns))
            return out
        if isinstance(m, MazeInfo):
            self.truth = m
            self.cell_size_m = m.cell_size_m
            return [RosMessage(t.maze, R.MAZE_INFO, m.stamp_ns, maze_info(m)),
                    self._walls(m.stamp_ns)]
        if isinstance(m, Event):
            return [RosMessage(t.rosout, R.LOG, m.stamp_ns, log(m))]
        return []

    def _walls(self, stamp_ns: int) -> RosMessage:
        """/walls: the mapped walls (ns ``walls``) and the true maze (ns ``maze``)."""
        markers: list[Any] = []
        for ns, src in (("walls", self._last_map), ("maze", self.truth)):
            if src is not None:
                markers += wall_markers(stamp_ns, width=src.width, height=src.height,
                                        cell_size_m=src.cell_size_m, h_walls=src.h_walls,
                                        v_walls=src.v_walls, ns=ns)
        return RosMessage(self.topics.walls, R.MARKER_ARRAY, stamp_ns,
                          new(R.MARKER_ARRAY, markers=markers))
