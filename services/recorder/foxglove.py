"""Bus messages to Foxglove's schemas: what the 3D panel draws of a run.

Pure: no zenoh, no MCAP. :class:`FoxgloveScene` is fed the decoded bus messages in the order
they were recorded (and the true maze when the simulator's queryable answers) and returns the
Foxglove messages to write, each stamped with the simulation time of its source:

- ``walls`` (``foxglove.SceneUpdate``): the true maze walls as cubes, coloured by what the
  robot's map (``obstacles``) knows of each: known (mapped as a wall), unknown (not yet
  sensed), missed (mapped open but a wall) and phantom (mapped as a wall where there is
  none); start and goal cells as floor tiles. Before the true maze is known, the mapped walls
  alone. Emitted when the map's version changes or the maze arrives.
- ``plan`` (``foxglove.SceneUpdate``): the planned path as a line through cell centres and
  the current waypoint as a sphere; emitted when the plan changes.
- ``tf`` (``foxglove.FrameTransform``): map -> base_link from each odom.
- ``scan`` (``foxglove.LaserScan``): each scan in base_link. Rays with no return keep the
  finite value the simulator gives them (range_max + 1), so they show as a ring just beyond
  the LIDAR's reach.
- ``trail`` (``foxglove.PosesInFrame``): the path the robot drove, every ``trail_every``
  odometry messages.
- ``log`` (``foxglove.Log``): each event.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np
from mazebot.common import topics as T
from mazebot.common.maze import Maze
from mazebot.common.messages import (
    OPEN,
    UNKNOWN,
    WALL,
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    WallMap,
)

from . import fxtypes as fx


class SceneConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the Foxglove scene looks. Lengths in metres."""

    wall_height_m: float = 0.25
    wall_thickness_m: float = 0.04
    path_thickness_m: float = 0.04
    waypoint_diameter_m: float = 0.12
    trail_every: int = 10
    trail_max_poses: int = 1000
    trail_min_step_m: float = 0.05


#: Derived channel name (under the namespace) -> Foxglove type.
CHANNELS: dict[str, type[msgspec.Struct]] = {
    "foxglove/walls": fx.SceneUpdate,
    "foxglove/plan": fx.SceneUpdate,
    "foxglove/tf": fx.FrameTransform,
    "foxglove/scan": fx.LaserScan,
    "foxglove/trail": fx.PosesInFrame,
    "foxglove/log": fx.Log,
}

#: Wall colours by category.
COLORS: dict[str, fx.Color] = {
    "known": fx.Color(r=0.15, g=0.35, b=0.85, a=1.0),
    "unknown": fx.Color(r=0.6, g=0.6, b=0.6, a=0.35),
    "missed": fx.Color(r=0.9, g=0.1, b=0.1, a=1.0),
    "phantom": fx.Color(r=0.9, g=0.2, b=0.9, a=0.8),
    "start": fx.Color(r=0.2, g=0.4, b=1.0, a=0.35),
    "goal": fx.Color(r=0.1, g=0.8, b=0.2, a=0.45),
    "path": fx.Color(r=0.1, g=0.8, b=0.2, a=1.0),
    "waypoint": fx.Color(r=1.0, g=0.8, b=0.0, a=1.0),
}

_LEVELS = {"collision": fx.LogLevel.ERROR, "no_path": fx.LogLevel.WARNING,
           "timeout": fx.LogLevel.WARNING, "goal_reached": fx.LogLevel.INFO,
           "info": fx.LogLevel.INFO}


@dataclass(frozen=True)
class Derived:
    """One Foxglove message to write on channel ``channel`` (a name in :data:`CHANNELS`)."""

    channel: str
    stamp_ns: int
    data: bytes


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
         color: fx.Color) -> fx.CubePrimitive:
    return fx.CubePrimitive(pose=fx.Pose(position=fx.Vector3(x=x, y=y, z=z)),
                            size=fx.Vector3(x=sx, y=sy, z=sz), color=color)


class FoxgloveScene:
    """Turns recorded bus messages into Foxglove messages (see the module docstring)."""

    def __init__(self, cfg: SceneConfig | None = None) -> None:
        self.cfg = cfg or SceneConfig()
        self.truth: Maze | None = None
        self.mapped: Maze | None = None
        self._map_version: int | None = None
        self._last_plan: tuple[object, ...] | None = None
        self._trail: list[fx.Pose] = []
        self._last_trail_xy: tuple[float, float] | None = None
        self._odom_count = 0
        self.last_stamp_ns = 0

    # ----- inputs -----------------------------------------------------------------------
    def set_maze(self, info: MazeInfo) -> list[Derived]:
        """The true maze arrived (simulator's queryable)."""
        self.truth = Maze.from_info(info)
        return [self._walls(self.last_stamp_ns)]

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
        return []

    # ----- conversions ------------------------------------------------------------------
    def _walls(self, stamp_ns: int) -> Derived:
        c = self.cfg
        ref = self.truth or self.mapped
        entities: list[fx.SceneEntity] = []
        t = fx.Time.from_ns(stamp_ns)
        if ref is not None:
            s, th, hz = ref.cell_size_m, c.wall_thickness_m, c.wall_height_m
            for name, (hmask, vmask) in wall_categories(self.truth, self.mapped).items():
                cubes = [_box((i + 0.5) * s, j * s, hz / 2, s + th, th, hz, COLORS[name])
                         for j, i in np.argwhere(hmask).tolist()]
                cubes += [_box(i * s, (j + 0.5) * s, hz / 2, th, s + th, hz, COLORS[name])
                          for j, i in np.argwhere(vmask).tolist()]
                entities.append(fx.SceneEntity(
                    timestamp=t, frame_id="map", id=f"walls/{name}", cubes=cubes,
                    metadata=[fx.KeyValuePair(key="category", value=name),
                              fx.KeyValuePair(key="count", value=str(len(cubes)))]))
            tiles = [_box((ref.start[0] + 0.5) * s, (ref.start[1] + 0.5) * s, 0.005,
                          s * 0.9, s * 0.9, 0.01, COLORS["start"])]
            tiles += [_box((g[0] + 0.5) * s, (g[1] + 0.5) * s, 0.005, s * 0.9, s * 0.9, 0.01,
                           COLORS["goal"]) for g in ref.goals]
            entities.append(fx.SceneEntity(timestamp=t, frame_id="map", id="cells",
                                           cubes=tiles))
        return Derived("foxglove/walls", stamp_ns, fx.encode(fx.SceneUpdate(entities=entities)))

    def _map(self, msg: WallMap) -> list[Derived]:
        if self.mapped is None or (self.mapped.width, self.mapped.height) != (msg.width,
                                                                              msg.height):
            self.mapped = Maze.from_wallmap(msg)
            self._map_version = None
        if msg.version == self._map_version:
            return []
        self.mapped.update_from_wallmap(msg)
        self._map_version = msg.version
        return [self._walls(msg.stamp_ns)]

    def _plan(self, msg: Plan) -> list[Derived]:
        key = (msg.status, tuple(map(tuple, msg.path)), msg.next_x_m, msg.next_y_m)
        if key == self._last_plan:
            return []
        self._last_plan = key
        c = self.cfg
        ref = self.truth or self.mapped
        s = ref.cell_size_m if ref is not None else 1.0
        t = fx.Time.from_ns(msg.stamp_ns)
        points = [fx.Point3(x=(i + 0.5) * s, y=(j + 0.5) * s, z=0.03) for i, j in msg.path]
        lines = [fx.LinePrimitive(type=fx.LineType.LINE_STRIP, pose=fx.Pose(),
                                  thickness=c.path_thickness_m, scale_invariant=False,
                                  points=points, color=COLORS["path"])] if points else []
        d = c.waypoint_diameter_m
        sphere = fx.SpherePrimitive(
            pose=fx.Pose(position=fx.Vector3(x=msg.next_x_m, y=msg.next_y_m, z=d / 2)),
            size=fx.Vector3(x=d, y=d, z=d), color=COLORS["waypoint"])
        entity = fx.SceneEntity(
            timestamp=t, frame_id="map", id="plan", lines=lines, spheres=[sphere],
            metadata=[fx.KeyValuePair(key="status", value=msg.status),
                      fx.KeyValuePair(key="planner", value=msg.planner),
                      fx.KeyValuePair(key="path_cells", value=str(len(msg.path)))])
        return [Derived("foxglove/plan", msg.stamp_ns,
                        fx.encode(fx.SceneUpdate(entities=[entity])))]

    def _odom(self, msg: Odometry) -> list[Derived]:
        t = fx.Time.from_ns(msg.stamp_ns)
        rot = fx.Quaternion.from_yaw(msg.yaw_rad)
        out = [Derived("foxglove/tf", msg.stamp_ns, fx.encode(fx.FrameTransform(
            timestamp=t, parent_frame_id=msg.frame_id or "map", child_frame_id="base_link",
            translation=fx.Vector3(x=msg.x_m, y=msg.y_m, z=0.0), rotation=rot)))]
        c = self.cfg
        last = self._last_trail_xy
        if last is None or (msg.x_m - last[0]) ** 2 + (msg.y_m - last[1]) ** 2 >= \
                c.trail_min_step_m ** 2:
            # Rounded (1 mm, 1e-4): the whole trail is re-sent each time, keep it small.
            self._trail.append(fx.Pose(
                position=fx.Vector3(x=round(msg.x_m, 3), y=round(msg.y_m, 3), z=0.01),
                orientation=fx.Quaternion(z=round(rot.z, 4), w=round(rot.w, 4))))
            self._last_trail_xy = (msg.x_m, msg.y_m)
            del self._trail[:-c.trail_max_poses]
        if self._odom_count % max(c.trail_every, 1) == 0:
            out.append(Derived("foxglove/trail", msg.stamp_ns, fx.encode(fx.PosesInFrame(
                timestamp=t, frame_id=msg.frame_id or "map", poses=list(self._trail)))))
        self._odom_count += 1
        return out

    def _scan(self, msg: LaserScan) -> Derived:
        n = len(msg.ranges_m)
        end = msg.angle_min_rad + max(n - 1, 0) * msg.angle_increment_rad
        return Derived("foxglove/scan", msg.stamp_ns, fx.encode(fx.LaserScan(
            timestamp=fx.Time.from_ns(msg.stamp_ns), frame_id=msg.frame_id, pose=fx.Pose(),
            start_angle=msg.angle_min_rad, end_angle=end, ranges=list(msg.ranges_m),
            intensities=[])))

    def _log(self, msg: Event) -> Derived:
        text = f"{msg.kind}: {msg.message}"
        if msg.kind != "info":
            text += f" at ({msg.x_m:.2f}, {msg.y_m:.2f}) m, cell {tuple(msg.cell)}"
        return Derived("foxglove/log", msg.stamp_ns, fx.encode(fx.Log(
            timestamp=fx.Time.from_ns(msg.stamp_ns), level=_LEVELS.get(msg.kind,
                                                                       fx.LogLevel.INFO),
            message=text, name=msg.source, file="", line=0)))
