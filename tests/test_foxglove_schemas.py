"""Foxglove's own schemas as the reference, and the checks against them.

Foxglove publishes its message schemas as the PyPI package ``foxglove-schemas-protobuf``; its
descriptors are the reference here. This module holds the check of one Foxglove JSON message
(:func:`check_message`, used by ``tests/test_foxglove_channels.py`` on everything the
converter and the recorder produce):

- the JSON, times turned from Foxglove's ``{"sec", "nsec"}`` into protobuf's JSON form,
  parses into the official message with ``json_format.ParseDict`` (unknown fields rejected);
- a strict walk over the descriptor finds every official field present (Foxglove's JSON
  decoding wants them all), no other field, and each value of the field's JSON type
  (ParseDict alone would accept ``"1.5"`` for a double or ``1.0`` for a uint32);
- enum values are ones Foxglove defines.

Here: every :mod:`fxtypes` struct, fully populated, passes the check, and our JSON Schemas
(:func:`fxtypes.schema_of`) and enums agree with the descriptors.
"""

from __future__ import annotations

import base64
import enum
import importlib
import json
import math
from typing import Any

import msgspec
import pytest
from google.protobuf import json_format
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.duration_pb2 import Duration as PbDuration
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp as PbTimestamp
from mazebot.services.recorder import fxtypes as fx

TIMESTAMP = "google.protobuf.Timestamp"
DURATION = "google.protobuf.Duration"

_NUMBER = {FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT}
_SIGNED = {FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_SINT32,
           FieldDescriptor.TYPE_SINT64, FieldDescriptor.TYPE_SFIXED32,
           FieldDescriptor.TYPE_SFIXED64}
_UNSIGNED = {FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_UINT64,
             FieldDescriptor.TYPE_FIXED32, FieldDescriptor.TYPE_FIXED64}


def official(schema_name: str) -> type[Message]:
    """The foxglove_schemas_protobuf message class for a schema name (``foxglove.Log``)."""
    pkg, name = schema_name.split(".")
    assert pkg == "foxglove", schema_name
    cls: type[Message] = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"),
                                 name)
    assert cls.DESCRIPTOR.full_name == schema_name
    return cls


# ----- Foxglove JSON -> protobuf JSON ---------------------------------------------------------
def _ns(value: Any, path: str) -> int:
    assert isinstance(value, dict) and set(value) == {"sec", "nsec"}, f"{path}: {value!r}"
    sec, nsec = value["sec"], value["nsec"]
    for v in (sec, nsec):
        assert isinstance(v, int) and not isinstance(v, bool), f"{path}: {value!r}"
    assert 0 <= nsec < 1_000_000_000, f"{path}: nsec {nsec}"
    return int(sec) * 1_000_000_000 + int(nsec)


def to_proto_json(value: Any, desc: Descriptor, path: str = "$") -> Any:
    """Foxglove's JSON of a message of type ``desc`` in protobuf's JSON mapping: times and
    durations as their RFC 3339 / ``"1.5s"`` strings; everything else unchanged."""
    if desc.full_name in (TIMESTAMP, DURATION):
        pb = PbTimestamp() if desc.full_name == TIMESTAMP else PbDuration()
        ns = _ns(value, path)
        if desc.full_name == TIMESTAMP:
            assert ns >= 0, f"{path}: negative timestamp"
        pb.FromNanoseconds(ns)
        return pb.ToJsonString()
    if not isinstance(value, dict):
        return value  # ParseDict reports it
    out = dict(value)
    for f in desc.fields:
        if f.message_type is None or f.name not in value:
            continue
        v = value[f.name]
        if f.is_repeated and isinstance(v, list):
            out[f.name] = [to_proto_json(x, f.message_type, f"{path}.{f.name}[{i}]")
                           for i, x in enumerate(v)]
        else:
            out[f.name] = to_proto_json(v, f.message_type, f"{path}.{f.name}")
    return out


# ----- strict walk over the descriptor ---------------------------------------------------------
def _check_scalar(v: Any, f: FieldDescriptor, path: str) -> list[str]:
    t = f.type
    ok: bool
    if t in _NUMBER:
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    elif t in _SIGNED or t in _UNSIGNED:
        ok = isinstance(v, int) and not isinstance(v, bool) and (t in _SIGNED or v >= 0)
    elif t == FieldDescriptor.TYPE_BOOL:
        ok = isinstance(v, bool)
    elif t == FieldDescriptor.TYPE_STRING:
        ok = isinstance(v, str)
    elif t == FieldDescriptor.TYPE_BYTES:  # Foxglove's JSON: base64 text
        ok = isinstance(v, str)
        if ok:
            base64.b64decode(v, validate=True)
    elif t == FieldDescriptor.TYPE_ENUM:
        ok = (isinstance(v, int) and not isinstance(v, bool)
              and v in f.enum_type.values_by_number)
    else:
        return [f"{path}: unexpected proto type {t}"]
    return [] if ok else [f"{path}: {v!r} is not a valid {_type_name(f)}"]


def _type_name(f: FieldDescriptor) -> str:
    if f.message_type is not None:
        return f.message_type.full_name
    if f.enum_type is not None:
        return f.enum_type.full_name
    names = {v: k for k, v in vars(FieldDescriptor).items() if k.startswith("TYPE_")}
    return names[f.type].removeprefix("TYPE_").lower()


def mismatches(value: Any, desc: Descriptor, path: str = "$") -> list[str]:
    """Every way ``value`` (Foxglove JSON) differs from the official message ``desc``:
    missing or extra fields at any depth, values of the wrong JSON type."""
    if desc.full_name in (TIMESTAMP, DURATION):
        try:
            _ns(value, path)
        except AssertionError as e:
            return [str(e)]
        return []
    if not isinstance(value, dict):
        return [f"{path}: {value!r} is not an object ({desc.full_name})"]
    names = [f.name for f in desc.fields]
    out = [f"{path}.{n}: missing (required by {desc.full_name})" for n in names
           if n not in value]
    out += [f"{path}.{n}: not a field of {desc.full_name}" for n in value if n not in names]
    for f in desc.fields:
        if f.name not in value:
            continue
        v, p = value[f.name], f"{path}.{f.name}"
        items = list(enumerate(v)) if f.is_repeated and isinstance(v, list) else None
        if f.is_repeated and items is None:
            out.append(f"{p}: {v!r} is not an array")
            continue
        for i, x in items if items is not None else [(None, v)]:
            q = p if i is None else f"{p}[{i}]"
            if f.message_type is not None:
                out += mismatches(x, f.message_type, q)
            else:
                out += _check_scalar(x, f, q)
    return out


def check_message(schema_name: str, data: bytes) -> Message:
    """One Foxglove JSON message: strict walk, then ParseDict into the official class."""
    cls = official(schema_name)
    value = json.loads(data)
    assert mismatches(value, cls.DESCRIPTOR) == []
    return json_format.ParseDict(to_proto_json(value, cls.DESCRIPTOR), cls(),
                                 ignore_unknown_fields=False)


# ----- the fxtypes structs ------------------------------------------------------------------
def test_every_fxtypes_struct_fully_populated_matches_the_official_message() -> None:
    """Primitives the converter leaves empty (arrows, texts, models ...) and deletions:
    one of each, every list non-empty, so every nested field is walked."""
    pose = fx.Pose(position=fx.Vector3(x=1.0, y=2.0, z=3.0), orientation=fx.Quaternion())
    c = fx.Color(r=1.0, g=0.0, b=0.0, a=1.0)
    v = fx.Vector3(x=1.0, y=1.0, z=1.0)
    p = [fx.Point3(x=0.0, y=0.0, z=0.0), fx.Point3(x=1.0, y=0.0, z=0.0),
         fx.Point3(x=0.0, y=1.0, z=0.0)]
    t = fx.Time(sec=1, nsec=2)
    entity = fx.SceneEntity(
        timestamp=t, frame_id="map", id="all", lifetime=fx.Duration(sec=1, nsec=5),
        frame_locked=True, metadata=[fx.KeyValuePair(key="k", value="v")],
        arrows=[fx.ArrowPrimitive(pose=pose, shaft_length=1.0, shaft_diameter=0.1,
                                  head_length=0.2, head_diameter=0.2, color=c)],
        cubes=[fx.CubePrimitive(pose=pose, size=v, color=c)],
        spheres=[fx.SpherePrimitive(pose=pose, size=v, color=c)],
        cylinders=[fx.CylinderPrimitive(pose=pose, size=v, bottom_scale=1.0, top_scale=0.5,
                                        color=c)],
        lines=[fx.LinePrimitive(type=fx.LineType.LINE_LIST, pose=pose, thickness=0.1,
                                scale_invariant=True, points=p[:2], color=c, colors=[c, c],
                                indices=[0, 1])],
        triangles=[fx.TriangleListPrimitive(pose=pose, points=p, color=c, colors=[c, c, c],
                                            indices=[0, 1, 2])],
        texts=[fx.TextPrimitive(pose=pose, billboard=True, font_size=12.0,
                                scale_invariant=True, color=c, text="hi")],
        models=[fx.ModelPrimitive(pose=pose, scale=v, color=c, override_color=False,
                                  url="", media_type="model/gltf-binary", data=b"\x00glb")])
    update = fx.SceneUpdate(
        deletions=[fx.SceneEntityDeletion(timestamp=t, type=fx.SceneEntityDeletionType.ALL,
                                          id="")],
        entities=[entity])
    pb = check_message("foxglove.SceneUpdate", fx.encode(update))
    assert pb.entities[0].models[0].data == b"\x00glb"
    assert pb.entities[0].lifetime.ToNanoseconds() == 1_000_000_005
    assert pb.deletions[0].type == official("foxglove.SceneEntityDeletion").ALL


# ----- our JSON Schemas and enums ------------------------------------------------------------
def schema_mismatches(schema: dict[str, Any], desc: Descriptor, path: str = "$") -> list[str]:
    """Where a JSON Schema (``fxtypes.schema_of``) disagrees with the descriptor."""
    if desc.full_name in (TIMESTAMP, DURATION):
        want = "time" if desc.full_name == TIMESTAMP else "duration"
        ok = (schema.get("title") == want and set(schema["properties"]) == {"sec", "nsec"}
              and set(schema["required"]) == {"sec", "nsec"}
              and all(p["type"] == "integer" for p in schema["properties"].values()))
        return [] if ok else [f"{path}: not Foxglove's {want} schema"]
    out: list[str] = []
    if schema.get("type") != "object":
        return [f"{path}: not an object schema"]
    if desc.full_name.startswith("foxglove.") and schema.get("title") != desc.full_name:
        out.append(f"{path}: title {schema.get('title')!r} != {desc.full_name}")
    names = [f.name for f in desc.fields]
    props = schema["properties"]
    if list(props) != names:
        out.append(f"{path}: properties {list(props)} != {names}")
    if sorted(schema.get("required", [])) != sorted(names):
        out.append(f"{path}: required {schema.get('required')} != {names}")
    for f in desc.fields:
        if f.name not in props:
            continue
        s, p = props[f.name], f"{path}.{f.name}"
        if f.is_repeated:
            if s.get("type") != "array":
                out.append(f"{p}: not an array")
                continue
            s = s["items"]
        if f.message_type is not None:
            out += schema_mismatches(s, f.message_type, p)
        elif f.enum_type is not None:
            consts = {o["title"]: o["const"] for o in s.get("oneOf", [])}
            want_c = {v.name: v.number for v in f.enum_type.values}
            if consts != want_c:
                out.append(f"{p}: enum {consts} != {want_c}")
        else:
            want_t = ("number" if f.type in _NUMBER else "integer"
                      if f.type in _SIGNED | _UNSIGNED else "boolean"
                      if f.type == FieldDescriptor.TYPE_BOOL else "string")
            if s.get("type") != want_t:
                out.append(f"{p}: type {s.get('type')!r} != {want_t!r}")
            if f.type in _UNSIGNED and s.get("minimum") != 0:
                out.append(f"{p}: unsigned without minimum 0")
            if f.type == FieldDescriptor.TYPE_BYTES and s.get("contentEncoding") != "base64":
                out.append(f"{p}: bytes without base64 contentEncoding")
    return out


@pytest.mark.parametrize("typ", fx.TOP_LEVEL, ids=lambda t: t.__name__)
def test_our_json_schemas_agree_with_the_official_descriptors(
        typ: type[msgspec.Struct]) -> None:
    desc = official(fx.schema_name(typ)).DESCRIPTOR
    assert schema_mismatches(fx.schema_of(typ), desc) == []


@pytest.mark.parametrize(("ours", "theirs"), [
    (fx.LineType, "foxglove.LinePrimitive.Type"),
    (fx.LogLevel, "foxglove.Log.Level"),
    (fx.SceneEntityDeletionType, "foxglove.SceneEntityDeletion.Type"),
], ids=lambda x: getattr(x, "__name__", x))
def test_our_enums_are_foxglove_enums(ours: type[enum.IntEnum], theirs: str) -> None:
    msg_name, enum_name = theirs.rsplit(".", 1)
    e = official(msg_name).DESCRIPTOR.enum_types_by_name[enum_name]
    assert {m.name: int(m.value) for m in ours} == {v.name: v.number for v in e.values}
