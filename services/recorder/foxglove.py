"""Bus messages to Foxglove's schemas: what the 3D panel, the plots and the logs show of a run.

One code path for the recording and the live view (``mazebot view``): :class:`FoxgloveScene`
is fed the decoded bus messages in the order they were published (and the true maze when the
simulator's queryable answers) and returns the Foxglove messages to write or send, each
stamped with the simulation time of its source. The messages are built with the official
``foxglove-sdk`` schema types (``foxglove.messages``) and encoded by it (protobuf, with the
SDK's schema: the Foxglove app decodes them natively), so the channels cannot drift from
Foxglove's schemas.

- ``walls`` (``foxglove.SceneUpdate``): the true maze walls as cubes, coloured by what the
  robot's map (``obstacles``) knows of each: known (mapped as a wall), unknown (not yet
  sensed), missed (mapped open but a wall) and phantom (mapped as a wall where there is
  none); start and goal cells as floor tiles. Before the true maze is known, the mapped walls
  alone. Emitted when the map's version changes or the maze arrives.
- ``plan`` (``foxglove.SceneUpdate``): the planned path as a line through cell centres and
  the current waypoint as a sphere; emitted when the plan changes.
- ``robot`` (``foxglove.SceneUpdate``): the robot drawn from ``sim/burger.urdf`` (its visual
  cylinders and spheres, in ``base_link``, frame-locked) and a heading arrow; emitted with
  the first odometry.
- ``tf`` (``foxglove.FrameTransforms``): with each odom, the whole tree of
  :mod:`mazebot.common.frames` (``map -> odom -> base_footprint -> base_link -> base_scan``),
  stamped with it: the odometry as ``odom -> base_footprint``, the fixed joints alongside, so
  a client that joins late or seeks has every frame from the next odometry on.
- ``scan`` (``foxglove.LaserScan``): each scan in ``base_scan``. A ray with no return (range >
  range_max, see docs/conventions.md) is sent as +inf (REP-117's "no return"), which
  Foxglove does not draw, instead of the bus's finite range_max + 1 ring.
- ``trail`` (``foxglove.PosesInFrame``): the path the robot drove, every ``trail_every``
  odometry messages.
- ``log`` (``foxglove.Log``): each event.
- ``status`` (JSON, ``mazebot.RunStatus``): per plan, the plan's status, cells, moves so far,
  the cross-track error (the controller's metric: distance from the segment between the last
  two waypoints) and the controller's distance and heading errors, for plot and state panels.

A robot of a fleet (:class:`FleetMember`) is drawn the same way with its frames under its
namespace (``map -> bot1/odom -> bot1/base_footprint -> ...``, see
:func:`mazebot.common.frames.robot_frame`), its body, plan and waypoint in its own colour,
and the cells it holds (the plan's path: in a fleet, its cell and the next) as translucent
squares in that colour on ``plan``; it draws no ``walls``, which the fleet draws once for
every robot (:mod:`.fleetscene`).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from typing import Any

import msgspec
import numpy as np
from foxglove import messages as fm

from mazebot.common import frames as F
from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.messages import (
    OPEN,
    UNKNOWN,
    WALL,
    Cell,
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
    json_schema,
)
from mazebot.services.controller.core import cross_track_m
from mazebot.services.controller.metrics import driven_segment


class SceneConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the Foxglove scene looks. Lengths in metres."""

    wall_height_m: float = 0.25
    wall_thickness_m: float = 0.04
    path_thickness_m: float = 0.04
    waypoint_diameter_m: float = 0.12
    trail_every: int = 10
    trail_max_poses: int = 1000
    trail_min_step_m: float = 0.05


class RunStatus(msgspec.Struct, frozen=True, kw_only=True):
    """The run's state at one plan, for Foxglove's plot and state panels."""

    stamp_ns: int
    status: str
    planner: str
    cell: Cell
    arrived: Cell
    moves: int
    path_cells: int
    replans: int
    map_version: int
    cross_track_m: float
    distance_error_m: float
    heading_error_rad: float


#: Derived channel name (under the namespace) -> its type: a ``foxglove.messages`` type
#: (protobuf, the SDK's schema) or a msgspec Struct (JSON, its JSON Schema).
CHANNELS: dict[str, type[Any]] = {
    "foxglove/walls": fm.SceneUpdate,
    "foxglove/plan": fm.SceneUpdate,
    "foxglove/robot": fm.SceneUpdate,
    "foxglove/tf": fm.FrameTransforms,
    "foxglove/scan": fm.LaserScan,
    "foxglove/trail": fm.PosesInFrame,
    "foxglove/log": fm.Log,
    "foxglove/status": RunStatus,
}


@dataclass(frozen=True)
class ChannelSchema:
    """How one derived channel is written: MCAP/WebSocket schema and message encodings."""

    name: str
    encoding: str
    data: bytes
    message_encoding: str


def channel_schema(channel: str) -> ChannelSchema:
    """The schema of a derived channel (a name in :data:`CHANNELS`)."""
    typ = CHANNELS[channel]
    if issubclass(typ, msgspec.Struct):
        return ChannelSchema(f"mazebot.{typ.__name__}", "jsonschema",
                             msgspec.json.encode(json_schema(typ)), "json")
    s = typ.get_schema()
    return ChannelSchema(s.name, s.encoding, bytes(s.data), "protobuf")


def _rgba(r: float, g: float, b: float, a: float) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


#: Wall colours by category.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "known": (0.15, 0.35, 0.85, 1.0),
    "unknown": (0.6, 0.6, 0.6, 0.35),
    "missed": (0.9, 0.1, 0.1, 1.0),
    "phantom": (0.9, 0.2, 0.9, 0.8),
    "start": (0.2, 0.4, 1.0, 0.35),
    "goal": (0.1, 0.8, 0.2, 0.45),
    "path": (0.1, 0.8, 0.2, 1.0),
    "waypoint": (1.0, 0.8, 0.0, 1.0),
    "robot": (0.25, 0.25, 0.28, 1.0),
    "wheel": (0.08, 0.08, 0.08, 1.0),
    "heading": (1.0, 0.45, 0.0, 1.0),
}

RGBA = tuple[float, float, float, float]

#: A fleet's robot colours, in order (matplotlib's tab10: blue, orange, green, red, purple,
#: brown, pink, grey, olive, cyan); an eleventh robot takes the first again.
PALETTE: tuple[RGBA, ...] = tuple(
    (int(h[0:2], 16) / 255, int(h[2:4], 16) / 255, int(h[4:6], 16) / 255, 1.0)
    for h in ("1f77b4", "ff7f0e", "2ca02c", "d62728", "9467bd", "8c564b", "e377c2",
              "7f7f7f", "bcbd22", "17becf"))
#: Opacity of the squares of the cells a fleet's robot holds.
HELD_ALPHA = 0.35


@dataclass(frozen=True)
class FleetMember:
    """One robot of several in one scene: its frames under ``prefix`` (its namespace) and
    its ``colour`` (RGBA, 0..1)."""

    prefix: str
    colour: RGBA


_LEVELS = {"collision": fm.LogLevel.Error, "error": fm.LogLevel.Error,
           "no_path": fm.LogLevel.Warning, "timeout": fm.LogLevel.Warning,
           "goal_reached": fm.LogLevel.Info, "info": fm.LogLevel.Info}


@dataclass(frozen=True)
class Derived:
    """One Foxglove message to write on channel ``channel`` (a name in :data:`CHANNELS`)."""

    channel: str
    stamp_ns: int
    data: bytes


def timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
          q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z),
                   orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _transform(t: fm.Timestamp, parent: str, child: str, x: float = 0.0, y: float = 0.0,
               z: float = 0.0, yaw: float = 0.0) -> fm.FrameTransform:
    q = _quat(0.0, 0.0, yaw)
    return fm.FrameTransform(timestamp=t, parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=x, y=y, z=z),
                             rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def tree(odom: Odometry, *, prefix: str = "") -> list[fm.FrameTransform]:
    """The frame tree at ``odom``'s tick: ``map -> odom`` the identity (the simulator's
    odometry is the true pose, in ``map``), ``odom -> base_footprint`` the odometry, then the
    fixed joints (:data:`mazebot.common.frames.FIXED`). ``prefix``: a fleet's robot's
    namespace, its frames' prefix (:func:`mazebot.common.frames.robot_frame`)."""
    t = timestamp(odom.stamp_ns)

    def f(frame: str) -> str:
        return F.robot_frame(frame, prefix)

    return [_transform(t, F.MAP, f(F.ODOM)),
            _transform(t, f(F.ODOM), f(F.BASE_FOOTPRINT), odom.x_m, odom.y_m,
                       yaw=odom.yaw_rad),
            *(_transform(t, f(j.parent), f(j.child), j.x_m, j.y_m, j.z_m) for j in F.FIXED)]


def wall_categories(truth: Maze | None, mapped: Maze | None
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Boolean (h, v) edge masks per wall category (see the module docstring)."""
    if truth is None and mapped is None:
        return {}
    if truth is None:
        assert mapped is not None
        return {"known": (mapped.h == WALL, mapped.v == WALL)}
    th, tv = truth.h == WALL, truth.v == WALL
    if mapped is None:
        return {"unknown": (th, tv)}
    mh, mv = mapped.h, mapped.v
    return {"known": (th & (mh == WALL), tv & (mv == WALL)),
            "unknown": (th & (mh == UNKNOWN), tv & (mv == UNKNOWN)),
            "missed": (th & (mh == OPEN), tv & (mv == OPEN)),
            "phantom": (~th & (mh == WALL), ~tv & (mv == WALL))}


def _box(x: float, y: float, z: float, sx: float, sy: float, sz: float,
         color: str | RGBA) -> fm.CubePrimitive:
    """A cube coloured ``color``: a name in :data:`COLORS` or RGBA."""
    rgba = COLORS[color] if isinstance(color, str) else color
    return fm.CubePrimitive(pose=_pose(x, y, z), size=fm.Vector3(x=sx, y=sy, z=sz),
                            color=_rgba(*rgba))


# ----- the robot model -------------------------------------------------------------------------
def _floats(text: str | None, n: int = 3) -> tuple[float, ...]:
    vals = tuple(float(v) for v in (text or "").split())
    return vals if len(vals) == n else (0.0,) * n


def _origin(el: ET.Element | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    o = el.find("origin") if el is not None else None
    if o is None:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    return _floats(o.get("xyz")), _floats(o.get("rpy"))


def robot_primitives(urdf: str, *, body: RGBA | None = None
                     ) -> tuple[list[fm.CylinderPrimitive], list[fm.SpherePrimitive]]:
    """The visual (else collision) cylinders and spheres of a URDF's links, in its root
    link's frame: joint offsets one level deep from the root, as the burger's are (their
    rpy is 0); each shape's own rpy is kept, which is how the wheels lie sideways.
    ``body``: the colour of every link but the wheels (default :data:`COLORS`' robot)."""
    colours = {"robot": body or COLORS["robot"], "wheel": COLORS["wheel"]}
    root = ET.fromstring(urdf)
    offsets: dict[str, tuple[float, ...]] = {}
    for j in root.iter("joint"):
        child = j.find("child")
        if child is not None:
            offsets[child.get("link", "")] = _origin(j)[0]
    cylinders: list[fm.CylinderPrimitive] = []
    spheres: list[fm.SpherePrimitive] = []
    for link in root.iter("link"):
        jx, jy, jz = offsets.get(link.get("name", ""), (0.0, 0.0, 0.0))
        colour = "wheel" if "wheel" in link.get("name", "") else "robot"
        # A link without a visual (the burger's caster) is drawn from its collision shape.
        for vis in link.findall("visual") or link.findall("collision"):
            (x, y, z), rpy = _origin(vis)
            pose = _pose(jx + x, jy + y, jz + z, _quat(*rpy))
            geo = vis.find("geometry")
            cyl = geo.find("cylinder") if geo is not None else None
            sph = geo.find("sphere") if geo is not None else None
            if cyl is not None:
                d, h = 2 * float(cyl.get("radius", 0)), float(cyl.get("length", 0))
                cylinders.append(fm.CylinderPrimitive(
                    pose=pose, size=fm.Vector3(x=d, y=d, z=h), bottom_scale=1.0,
                    top_scale=1.0, color=_rgba(*colours[colour])))
            elif sph is not None:
                d = 2 * float(sph.get("radius", 0))
                spheres.append(fm.SpherePrimitive(pose=pose, size=fm.Vector3(x=d, y=d, z=d),
                                                  color=_rgba(*colours[colour])))
    return cylinders, spheres


def burger_urdf() -> str:
    return resources.files("mazebot.sim").joinpath("burger.urdf").read_text()


# ----- the converter ---------------------------------------------------------------------------
class FoxgloveScene:
    """Turns bus messages into Foxglove messages (see the module docstring)."""

    def __init__(self, cfg: SceneConfig | None = None, *, sampled: bool = False,
                 member: FleetMember | None = None) -> None:
        self.cfg = cfg or SceneConfig()
        #: Odometry arrives sampled (a live view): an exploring plan whose tick's odometry
        #: was not seen gives no status, rather than one with a cross-track error of 0.
        self.sampled = sampled
        #: One robot of a fleet (see the module docstring); None: the only robot.
        self.member = member
        self.truth: Maze | None = None
        self.mapped: Maze | None = None
        #: The version of the map last received (None: none yet).
        self.map_version: int | None = None
        self._last_plan: tuple[object, ...] | None = None
        self._trail: list[fm.Pose] = []
        self._last_trail_xy: tuple[float, float] | None = None
        self._odom_count = 0
        self._odoms: dict[int, Odometry] = {}
        self._cmd: VelocityCommand | None = None
        self._arrived: Cell | None = None
        self.moves = 0
        self.last_stamp_ns = 0

    def _frame(self, frame: str) -> str:
        return F.robot_frame(frame, self.member.prefix if self.member else "")

    def _colour(self, name: str) -> RGBA:
        """A robot's own colour (its body, plan and waypoint): a fleet member's, else
        :data:`COLORS`' ``name``."""
        return self.member.colour if self.member else COLORS[name]

    # ----- inputs -----------------------------------------------------------------------
    def set_maze(self, info: MazeInfo) -> list[Derived]:
        """The true maze arrived (simulator's queryable)."""
        self.truth = Maze.from_info(info)
        return [] if self.member else [self.walls(self.last_stamp_ns)]

    def on_message(self, topic: T.Topic, msg: msgspec.Struct) -> list[Derived]:
        """One decoded bus message (of ``topic.type``) -> the Foxglove messages it yields."""
        stamp = int(getattr(msg, "stamp_ns", 0))
        self.last_stamp_ns = max(self.last_stamp_ns, stamp)
        if isinstance(msg, Odometry):
            return self._odom(msg)
        if isinstance(msg, LaserScan):
            return [self._scan(msg)]
        if isinstance(msg, WallMap):
            return self._map(msg)
        if isinstance(msg, Plan):
            return self._plan(msg)
        if isinstance(msg, Event):
            return [self._log(msg)]
        if isinstance(msg, VelocityCommand):
            self._cmd = msg
        return []

    def robot(self, stamp_ns: int) -> Derived:
        """The robot model (``foxglove/robot``)."""
        cylinders, spheres = robot_primitives(
            burger_urdf(), body=self.member.colour if self.member else None)
        arrow = fm.ArrowPrimitive(pose=_pose(0.0, 0.0, 0.16), shaft_length=0.12,
                                  shaft_diameter=0.02, head_length=0.05, head_diameter=0.05,
                                  color=_rgba(*COLORS["heading"]))
        entity = fm.SceneEntity(timestamp=timestamp(stamp_ns),
                                frame_id=self._frame(F.BASE_LINK),
                                id="robot", frame_locked=True, cylinders=cylinders,
                                spheres=spheres, arrows=[arrow],
                                metadata=[fm.KeyValuePair(key="model", value="burger.urdf")])
        return Derived("foxglove/robot", stamp_ns, fm.SceneUpdate(entities=[entity]).encode())

    # ----- conversions ------------------------------------------------------------------
    def walls(self, stamp_ns: int) -> Derived:
        """The walls (``foxglove/walls``) of the true maze as :attr:`mapped` knows them."""
        c = self.cfg
        ref = self.truth or self.mapped
        entities: list[fm.SceneEntity] = []
        t = timestamp(stamp_ns)
        if ref is not None:
            s, th, hz = ref.cell_size_m, c.wall_thickness_m, c.wall_height_m
            for name, (hmask, vmask) in wall_categories(self.truth, self.mapped).items():
                cubes = [_box((i + 0.5) * s, j * s, hz / 2, s + th, th, hz, name)
                         for j, i in np.argwhere(hmask).tolist()]
                cubes += [_box(i * s, (j + 0.5) * s, hz / 2, th, s + th, hz, name)
                          for j, i in np.argwhere(vmask).tolist()]
                entities.append(fm.SceneEntity(
                    timestamp=t, frame_id=F.MAP, id=f"walls/{name}", cubes=cubes,
                    metadata=[fm.KeyValuePair(key="category", value=name),
                              fm.KeyValuePair(key="count", value=str(len(cubes)))]))
            tiles = [_box((ref.start[0] + 0.5) * s, (ref.start[1] + 0.5) * s, 0.005,
                          s * 0.9, s * 0.9, 0.01, "start")]
            tiles += [_box((g[0] + 0.5) * s, (g[1] + 0.5) * s, 0.005, s * 0.9, s * 0.9, 0.01,
                           "goal") for g in ref.goals]
            entities.append(fm.SceneEntity(timestamp=t, frame_id=F.MAP, id="cells",
                                           cubes=tiles))
        return Derived("foxglove/walls", stamp_ns, fm.SceneUpdate(entities=entities).encode())

    def _map(self, msg: WallMap) -> list[Derived]:
        if self.mapped is None or (self.mapped.width, self.mapped.height) != (msg.width,
                                                                              msg.height):
            self.mapped = Maze.from_wallmap(msg)
            self.map_version = None
        if msg.version == self.map_version:
            return []
        self.mapped.update_from_wallmap(msg)
        self.map_version = msg.version
        return [] if self.member else [self.walls(msg.stamp_ns)]

    def _plan(self, msg: Plan) -> list[Derived]:
        status = self._status(msg)
        out = [status] if status is not None else []
        key = (msg.status, tuple(map(tuple, msg.path)), msg.next_x_m, msg.next_y_m)
        if key == self._last_plan:
            return out
        self._last_plan = key
        c = self.cfg
        ref = self.truth or self.mapped
        s = ref.cell_size_m if ref is not None else 1.0
        points = [fm.Point3(x=(i + 0.5) * s, y=(j + 0.5) * s, z=0.03) for i, j in msg.path]
        lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(),
                                  thickness=c.path_thickness_m, scale_invariant=False,
                                  points=points, color=_rgba(*self._colour("path")))
                 ] if points else []
        d = c.waypoint_diameter_m
        sphere = fm.SpherePrimitive(pose=_pose(msg.next_x_m, msg.next_y_m, d / 2),
                                    size=fm.Vector3(x=d, y=d, z=d),
                                    color=_rgba(*self._colour("waypoint")))
        entity = fm.SceneEntity(
            timestamp=timestamp(msg.stamp_ns), frame_id=F.MAP, id="plan", lines=lines,
            spheres=[sphere],
            metadata=[fm.KeyValuePair(key="status", value=msg.status),
                      fm.KeyValuePair(key="planner", value=msg.planner),
                      fm.KeyValuePair(key="path_cells", value=str(len(msg.path)))])
        entities = [entity]
        if self.member is not None:
            entities.append(self._held(msg, s))
        out.append(Derived("foxglove/plan", msg.stamp_ns,
                           fm.SceneUpdate(entities=entities).encode()))
        return out

    def _held(self, msg: Plan, s: float) -> fm.SceneEntity:
        """A fleet's robot's cells (its plan's path: the cell it is in and the one it
        reserved next), squares on the floor in its translucent colour, over the start and
        goal tiles."""
        assert self.member is not None
        r, g, b, _ = self.member.colour
        cubes = [_box((i + 0.5) * s, (j + 0.5) * s, 0.015, s * 0.8, s * 0.8, 0.01,
                      (r, g, b, HELD_ALPHA)) for i, j in msg.path]
        return fm.SceneEntity(
            timestamp=timestamp(msg.stamp_ns), frame_id=F.MAP, id="held", cubes=cubes,
            metadata=[fm.KeyValuePair(key="robot", value=self.member.prefix),
                      fm.KeyValuePair(key="cells", value=str(len(cubes)))])

    def _status(self, msg: Plan) -> Derived | None:
        arrived = tuple(msg.arrived)
        if self._arrived is not None and arrived != self._arrived:
            self.moves += 1
        self._arrived = arrived  # type: ignore[assignment]
        odom = self._odoms.get(msg.stamp_ns)
        if odom is None and self.sampled and msg.status == "exploring":
            return None  # only an exploring plan's status has a cross-track error to miss
        xt = 0.0
        ref = self.truth or self.mapped
        segment = driven_segment(msg, cell_size_m=ref.cell_size_m if ref is not None else 1.0)
        if odom is not None and segment is not None and msg.status == "exploring":
            xt = cross_track_m(*segment, odom.x_m, odom.y_m)
        cmd = self._cmd
        status = RunStatus(
            stamp_ns=msg.stamp_ns, status=msg.status, planner=msg.planner, cell=msg.cell,
            arrived=msg.arrived, moves=self.moves, path_cells=len(msg.path),
            replans=msg.replans, map_version=msg.map_version, cross_track_m=round(xt, 6),
            distance_error_m=cmd.distance_error_m if cmd else 0.0,
            heading_error_rad=cmd.heading_error_rad if cmd else 0.0)
        return Derived("foxglove/status", msg.stamp_ns, msgspec.json.encode(status))

    def _odom(self, msg: Odometry) -> list[Derived]:
        # Odometry by stamp, for the plan of the same tick (cross-track); a few kept.
        self._odoms[msg.stamp_ns] = msg
        if len(self._odoms) > 8:
            del self._odoms[min(self._odoms)]
        t = timestamp(msg.stamp_ns)
        q = _quat(0.0, 0.0, msg.yaw_rad)
        out = [Derived("foxglove/tf", msg.stamp_ns,
                       fm.FrameTransforms(transforms=tree(
                           msg, prefix=self.member.prefix if self.member else "")).encode())]
        if self._odom_count == 0:
            out.append(self.robot(msg.stamp_ns))
        c = self.cfg
        last = self._last_trail_xy
        if last is None or (msg.x_m - last[0]) ** 2 + (msg.y_m - last[1]) ** 2 >= \
                c.trail_min_step_m ** 2:
            self._trail.append(_pose(msg.x_m, msg.y_m, 0.01, q))
            self._last_trail_xy = (msg.x_m, msg.y_m)
            del self._trail[:-c.trail_max_poses]
        if self._odom_count % max(c.trail_every, 1) == 0:
            out.append(Derived("foxglove/trail", msg.stamp_ns, fm.PosesInFrame(
                timestamp=t, frame_id=F.MAP, poses=list(self._trail)).encode()))
        self._odom_count += 1
        return out

    def _scan(self, msg: LaserScan) -> Derived:
        n = len(msg.ranges_m)
        end = msg.angle_min_rad + max(n - 1, 0) * msg.angle_increment_rad
        rmax = msg.range_max_m
        ranges = [r if r <= rmax else math.inf for r in msg.ranges_m]
        return Derived("foxglove/scan", msg.stamp_ns, fm.LaserScan(
            timestamp=timestamp(msg.stamp_ns), frame_id=self._frame(F.SCAN), pose=_pose(),
            start_angle=msg.angle_min_rad, end_angle=end, ranges=ranges,
            intensities=[]).encode())

    def _log(self, msg: Event) -> Derived:
        text = f"{msg.kind}: {msg.message}"
        if msg.kind != "info":
            text += f" at ({msg.x_m:.2f}, {msg.y_m:.2f}) m, cell {tuple(msg.cell)}"
        return Derived("foxglove/log", msg.stamp_ns, fm.Log(
            timestamp=timestamp(msg.stamp_ns), level=_LEVELS.get(msg.kind, fm.LogLevel.Info),
            message=text, name=msg.source, file="", line=0).encode())
