"""Foxglove's own message schemas, as frozen msgspec Structs, and their JSON Schemas.

Foxglove's 3D panel draws a JSON channel only when its schema name is one of Foxglove's
(``foxglove.SceneUpdate`` ...) and its messages carry exactly Foxglove's field names, times
as ``{"sec", "nsec"}``. Each Struct below mirrors one Foxglove schema field for field (no
defaults are left out when encoding: every field is present); :func:`schema_of` writes the
complete JSON Schema of a type, every nested type inlined (as Foxglove's published
``schemas/jsonschema/*.json`` are), enums as ``oneOf`` constants.
"""

from __future__ import annotations

import enum
import math
import typing
from typing import Any

import msgspec


class LineType(enum.IntEnum):
    """How input points are joined into lines."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class LogLevel(enum.IntEnum):
    """Log level."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class SceneEntityDeletionType(enum.IntEnum):
    """Which entities a SceneEntityDeletion matches."""

    MATCHING_ID = 0
    ALL = 1


class Time(msgspec.Struct, frozen=True, kw_only=True):
    """A timestamp: seconds and nanoseconds."""

    sec: int
    nsec: int

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


class Duration(msgspec.Struct, frozen=True, kw_only=True):
    """A duration: seconds and nanoseconds."""

    sec: int = 0
    nsec: int = 0


class Vector3(msgspec.Struct, frozen=True, kw_only=True):
    """A vector in 3D space that represents a direction only."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Point3(msgspec.Struct, frozen=True, kw_only=True):
    """A point representing a position in 3D space."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(msgspec.Struct, frozen=True, kw_only=True):
    """A quaternion representing a rotation in 3D space."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0

    @classmethod
    def from_yaw(cls, yaw_rad: float) -> Quaternion:
        """Rotation by ``yaw_rad`` counter-clockwise about +z."""
        return cls(z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


class Pose(msgspec.Struct, frozen=True, kw_only=True):
    """A position and orientation for an object or reference frame in 3D space."""

    position: Vector3 = msgspec.field(default_factory=Vector3)
    orientation: Quaternion = msgspec.field(default_factory=Quaternion)


class Color(msgspec.Struct, frozen=True, kw_only=True):
    """A color in RGBA format, each component between 0 and 1."""

    r: float
    g: float
    b: float
    a: float


class KeyValuePair(msgspec.Struct, frozen=True, kw_only=True):
    """A key with its associated value."""

    key: str
    value: str


class ArrowPrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing an arrow."""

    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class CubePrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a cube or rectangular prism."""

    pose: Pose
    size: Vector3
    color: Color


class SpherePrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a sphere or ellipsoid."""

    pose: Pose
    size: Vector3
    color: Color


class CylinderPrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a cylinder, elliptic cylinder, or truncated cone."""

    pose: Pose
    size: Vector3
    bottom_scale: float
    top_scale: float
    color: Color


class LinePrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a series of points connected by lines."""

    type: LineType
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: list[Point3]
    color: Color
    colors: list[Color] = msgspec.field(default_factory=list)
    indices: list[int] = msgspec.field(default_factory=list)


class TriangleListPrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a set of triangles or a surface tiled by triangles."""

    pose: Pose
    points: list[Point3]
    color: Color
    colors: list[Color] = msgspec.field(default_factory=list)
    indices: list[int] = msgspec.field(default_factory=list)


class TextPrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a text label."""

    pose: Pose
    billboard: bool
    font_size: float
    scale_invariant: bool
    color: Color
    text: str


class ModelPrimitive(msgspec.Struct, frozen=True, kw_only=True):
    """A primitive representing a 3D model file loaded from an external URL or embedded
    data."""

    pose: Pose
    scale: Vector3
    color: Color
    override_color: bool
    url: str
    media_type: str
    data: bytes


class SceneEntity(msgspec.Struct, frozen=True, kw_only=True):
    """A visual element in a 3D scene. An entity may be composed of multiple primitives
    which all share the same frame of reference."""

    timestamp: Time
    frame_id: str
    id: str
    lifetime: Duration = msgspec.field(default_factory=Duration)
    frame_locked: bool = False
    metadata: list[KeyValuePair] = msgspec.field(default_factory=list)
    arrows: list[ArrowPrimitive] = msgspec.field(default_factory=list)
    cubes: list[CubePrimitive] = msgspec.field(default_factory=list)
    spheres: list[SpherePrimitive] = msgspec.field(default_factory=list)
    cylinders: list[CylinderPrimitive] = msgspec.field(default_factory=list)
    lines: list[LinePrimitive] = msgspec.field(default_factory=list)
    triangles: list[TriangleListPrimitive] = msgspec.field(default_factory=list)
    texts: list[TextPrimitive] = msgspec.field(default_factory=list)
    models: list[ModelPrimitive] = msgspec.field(default_factory=list)


class SceneEntityDeletion(msgspec.Struct, frozen=True, kw_only=True):
    """Command to remove previously published entities."""

    timestamp: Time
    type: SceneEntityDeletionType
    id: str


class SceneUpdate(msgspec.Struct, frozen=True, kw_only=True):
    """An update to the entities displayed in a 3D scene."""

    deletions: list[SceneEntityDeletion] = msgspec.field(default_factory=list)
    entities: list[SceneEntity] = msgspec.field(default_factory=list)


class FrameTransform(msgspec.Struct, frozen=True, kw_only=True):
    """A transform between two reference frames in 3D space."""

    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class LaserScan(msgspec.Struct, frozen=True, kw_only=True):
    """A single scan from a planar laser range-finder."""

    timestamp: Time
    frame_id: str
    pose: Pose
    start_angle: float
    end_angle: float
    ranges: list[float]
    intensities: list[float]


class PosesInFrame(msgspec.Struct, frozen=True, kw_only=True):
    """An array of timestamped poses for an object or reference frame in 3D space."""

    timestamp: Time
    frame_id: str
    poses: list[Pose]


class Log(msgspec.Struct, frozen=True, kw_only=True):
    """A log message."""

    timestamp: Time
    level: LogLevel
    message: str
    name: str
    file: str
    line: int


#: The top-level Foxglove types mazebot writes, by class.
TOP_LEVEL: tuple[type[msgspec.Struct], ...] = (SceneUpdate, FrameTransform, LaserScan,
                                               PosesInFrame, Log)


def schema_name(typ: type[msgspec.Struct]) -> str:
    """Foxglove's schema name of a type, e.g. ``foxglove.SceneUpdate``."""
    return f"foxglove.{typ.__name__}"


_TITLES: dict[type, str] = {Time: "time", Duration: "duration"}
_UINT_FIELDS = {("LinePrimitive", "indices"), ("TriangleListPrimitive", "indices"),
                ("Log", "line")}


def _type_schema(tp: Any, owner: str, field: str) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    if origin is list:
        (item,) = typing.get_args(tp)
        return {"type": "array", "items": _type_schema(item, owner, field)}
    if isinstance(tp, type) and issubclass(tp, enum.IntEnum):
        return {"title": f"foxglove.{tp.__name__}", "description": (tp.__doc__ or "").strip(),
                "oneOf": [{"title": m.name, "const": int(m.value)} for m in tp]}
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return struct_schema(tp)
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        out: dict[str, Any] = {"type": "integer"}
        if (owner, field) in _UINT_FIELDS:
            out["minimum"] = 0
        return out
    if tp is float:
        return {"type": "number"}
    if tp is str:
        return {"type": "string"}
    if tp is bytes:
        return {"type": "string", "contentEncoding": "base64"}
    raise TypeError(f"no JSON Schema mapping for {tp!r} in {owner}.{field}")


def struct_schema(typ: type[msgspec.Struct]) -> dict[str, Any]:
    """The JSON Schema of one Foxglove Struct with every nested type inlined."""
    hints = typing.get_type_hints(typ)
    names = [f.name for f in msgspec.structs.fields(typ)]
    if typ in _TITLES:
        props: dict[str, Any] = {
            "sec": {"type": "integer"} if typ is Duration else {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        }
        return {"type": "object", "title": _TITLES[typ], "properties": props,
                "required": ["sec", "nsec"]}
    props = {n: _type_schema(hints[n], typ.__name__, n) for n in names}
    return {"title": schema_name(typ), "description": (typ.__doc__ or "").strip(),
            "type": "object", "properties": props, "required": names}


def schema_of(typ: type[msgspec.Struct]) -> dict[str, Any]:
    """The complete JSON Schema of a top-level Foxglove type (for an MCAP channel)."""
    out = struct_schema(typ)
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return out


_encoder = msgspec.json.Encoder()


def encode(msg: msgspec.Struct) -> bytes:
    """JSON bytes of a Foxglove message, every field present."""
    return _encoder.encode(msg)
