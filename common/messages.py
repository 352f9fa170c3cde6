"""One msgspec Struct per topic: the single definition of every message on the bus.

Conventions (docs/conventions.md): SI units named in the fields, REP-103 map frame (x east, y north,
yaw counter-clockwise from +x, origin at the south-west corner of cell (0, 0)), and
``stamp_ns`` the simulation time (int nanoseconds) of the tick that produced the message.
JSON on the wire; JSON has no NaN or infinity, so every float must be finite.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec

#: Tri-state wall knowledge, as the seed's ``Cell.walls``.
UNKNOWN = -1
OPEN = 0
WALL = 1

#: Simulation time, integer nanoseconds; bounded well inside MCAP's unsigned 64-bit log time
#: (2**62 ns is 146 years of simulated time).
Stamp = Annotated[int, msgspec.Meta(ge=0, le=2**62,
                                    description="simulation time, integer nanoseconds")]
#: Short names (frames, services, planners): bounded so no field can carry a payload.
Name = Annotated[str, msgspec.Meta(max_length=64)]
Text = Annotated[str, msgspec.Meta(max_length=4096)]
Cell = tuple[int, int]
WallState = Annotated[int, msgspec.Meta(ge=-1, le=1)]


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")


class Odometry(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Pose of base_link in the map frame and its body-frame velocity."""

    stamp_ns: Stamp
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float = 0.0
    w_radps: float = 0.0
    frame_id: Name = "map"
    #: This tick has a scan too (the simulator publishes it first): whoever joins the two
    #: waits for it, whatever order they arrive in.
    with_scan: bool = False

    def __post_init__(self) -> None:
        _finite("odometry", self.x_m, self.y_m, self.yaw_rad, self.v_mps, self.w_radps)


class LaserScan(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A planar LIDAR scan in the robot frame (base_link), like ROS sensor_msgs/LaserScan.

    Ray ``i`` points at ``angle_min_rad + i * angle_increment_rad`` counter-clockwise from the
    robot's +x axis. A ray with no return in [range_min_m, range_max_m] carries a range
    greater than ``range_max_m`` (the simulator writes ``range_max_m + 1``); never NaN.
    """

    stamp_ns: Stamp
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    ranges_m: Annotated[list[float], msgspec.Meta(max_length=4096)]
    frame_id: Name = "base_link"

    def __post_init__(self) -> None:
        _finite("scan limits", self.angle_min_rad, self.angle_increment_rad,
                self.range_min_m, self.range_max_m)
        ranges = self.ranges_m
        # Every scan is checked where it is made and where it is decoded: one sum and one
        # min over the ranges (a nan or an inf makes the sum so), the slow loop only to
        # name a bad value.
        if ranges and (not math.isfinite(sum(ranges)) or min(ranges) < 0.0):
            for r in ranges:
                if not math.isfinite(r) or r < 0.0:
                    raise ValueError(f"scan ranges must be finite and >= 0, got {r!r}")

    def angles_rad(self) -> list[float]:
        n = len(self.ranges_m)
        return [self.angle_min_rad + i * self.angle_increment_rad for i in range(n)]


class WallMap(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Tri-state wall knowledge, each edge stored once (two edge grids, row-major).

    ``h_walls[j * width + i]``, j in 0..height: the horizontal edge on the south side of cell
    (i, j) (j == height is the north boundary). ``v_walls[j * (width + 1) + i]``, i in 0..width:
    the vertical edge on the west side of cell (i, j) (i == width is the east boundary).
    Values: -1 unknown, 0 open, 1 wall.
    """

    stamp_ns: Stamp
    width: Annotated[int, msgspec.Meta(ge=1, le=1024)]
    height: Annotated[int, msgspec.Meta(ge=1, le=1024)]
    cell_size_m: Annotated[float, msgspec.Meta(gt=0)]
    version: Annotated[int, msgspec.Meta(ge=0)]
    h_walls: list[WallState]
    v_walls: list[WallState]
    sensing: Name = ""

    def __post_init__(self) -> None:
        if len(self.h_walls) != self.width * (self.height + 1):
            raise ValueError(
                f"h_walls has {len(self.h_walls)} entries, expected width*(height+1) = "
                f"{self.width * (self.height + 1)}")
        if len(self.v_walls) != (self.width + 1) * self.height:
            raise ValueError(
                f"v_walls has {len(self.v_walls)} entries, expected (width+1)*height = "
                f"{(self.width + 1) * self.height}")


class MazeInfo(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The true maze (ground truth), answered by the simulator's queryable for visualisation
    and scoring. Edge layout as :class:`WallMap`."""

    stamp_ns: Stamp
    name: str
    width: int
    height: int
    cell_size_m: float
    h_walls: list[WallState]
    v_walls: list[WallState]
    start: Cell
    goals: list[Cell]


PlanStatus = Literal["exploring", "reached", "no_path"]


class Plan(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The planner's answer for one tick.

    ``path`` is the whole path of cells from the robot's cell (first) to a goal cell (last);
    empty when there is no path. ``next_x_m, next_y_m`` is the next waypoint, a cell centre
    in the map frame (the robot's own cell centre when reached or no path). ``cell`` is the
    cell the robot is in (where the path starts), ``arrived`` the last cell whose centre the
    robot reached (the traversal of a run is the sequence of distinct ``arrived`` values).
    """

    stamp_ns: Stamp
    status: PlanStatus
    path: Annotated[list[Cell], msgspec.Meta(max_length=65536)]
    next_x_m: float
    next_y_m: float
    planner: Name
    cell: Cell = (0, 0)
    map_version: int = 0
    replans: int = 0
    diagonal: bool = False
    arrived: Cell = (0, 0)
    #: The competition task's phase (search, prove, return, speed_run, done); "" for reach.
    phase: Annotated[str, msgspec.Meta(max_length=16)] = ""
    #: Speed run: the start of the segment being driven (a cell centre, map frame); the
    #: waypoint is its end.
    from_x_m: float = 0.0
    from_y_m: float = 0.0

    def __post_init__(self) -> None:
        _finite("plan waypoint", self.next_x_m, self.next_y_m, self.from_x_m, self.from_y_m)


class VelocityCommand(msgspec.Struct, frozen=True, kw_only=True,
                      forbid_unknown_fields=True):
    """Body-frame velocity command (ROS geometry_msgs/Twist, planar).

    The controller also reports the errors it acted on, for plotting; other publishers may
    leave them at 0.
    """

    stamp_ns: Stamp
    linear_mps: float
    angular_radps: float
    distance_error_m: float = 0.0
    heading_error_rad: float = 0.0

    def __post_init__(self) -> None:
        # Finite only: the simulator clamps out-of-range values and counts them; NaN cannot
        # be represented in JSON at all.
        _finite("velocity command", self.linear_mps, self.angular_radps,
                self.distance_error_m, self.heading_error_rad)


EventKind = Literal["collision", "goal_reached", "no_path", "timeout", "info", "error",
                    "phase", "robot_contact"]


class Event(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Something that happened in the run (collision, goal reached, no path, ...)."""

    stamp_ns: Stamp
    kind: EventKind
    source: Name
    message: Text
    x_m: float = 0.0
    y_m: float = 0.0
    cell: Cell = (0, 0)


class RecorderAck(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The recorder holds every message of the ticks up to ``stamp_ns`` (its file has them
    once this is published)."""

    stamp_ns: Stamp


MESSAGE_TYPES: tuple[type[msgspec.Struct], ...] = (
    Odometry, LaserScan, WallMap, MazeInfo, Plan, VelocityCommand, Event, RecorderAck)

_encoder = msgspec.json.Encoder()


def encode(msg: msgspec.Struct) -> bytes:
    """JSON bytes of a message."""
    return _encoder.encode(msg)


_decoders: dict[type, msgspec.json.Decoder[Any]] = {}


def decode(payload: bytes, typ: type[msgspec.Struct]) -> Any:
    """Decode JSON bytes strictly into ``typ``; raises msgspec.ValidationError/DecodeError."""
    dec = _decoders.get(typ)
    if dec is None:
        dec = _decoders[typ] = msgspec.json.Decoder(typ)
    return dec.decode(payload)


def json_schema(typ: type[msgspec.Struct]) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) of one message type, for MCAP channels."""
    schema = msgspec.json.schema(typ)
    # msgspec returns {"$ref": "#/$defs/Name", "$defs": {...}}; inline the top level so tools
    # that read "properties" at the root (Foxglove) see the fields.
    ref = schema.get("$ref", "")
    defs = schema.get("$defs", {})
    name = ref.rsplit("/", 1)[-1]
    root = dict(defs.get(name, schema))
    others = {k: v for k, v in defs.items() if k != name}
    if others:
        root["$defs"] = others
    root["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return root
