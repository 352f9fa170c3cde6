"""The recorder's Foxglove channels against Foxglove's own schemas.

Foxglove publishes its message schemas as the PyPI package ``foxglove-schemas-protobuf``; its
descriptors are the reference here. For every Foxglove message the converter
(:mod:`services.recorder.foxglove`) produces, and for every ``foxglove.*`` channel the
recorder writes to MCAP:

- the JSON, times turned from Foxglove's ``{"sec", "nsec"}`` into protobuf's JSON form,
  parses into the official message with ``json_format.ParseDict`` (unknown fields rejected);
- a strict walk over the descriptor finds every official field present (Foxglove's JSON
  decoding wants them all), no other field, and each value of the field's JSON type
  (ParseDict alone would accept ``"1.5"`` for a double or ``1.0`` for a uint32);
- enum values are ones Foxglove defines.

Our JSON Schemas (:func:`fxtypes.schema_of`) and enums are compared with the descriptors too.
"""

from __future__ import annotations

import base64
import enum
import importlib
import json
import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import pytest
from google.protobuf import json_format
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.duration_pb2 import Duration as PbDuration
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp as PbTimestamp

from common import topics as T
from common.messages import Event, Plan, encode
from services.recorder import fxtypes as fx
from services.recorder.foxglove import CHANNELS, Derived, FoxgloveScene
from services.recorder.reader import read_bag
from services.recorder.writer import BagWriter
from tests.recorder_samples import lockstep_run, seed_maze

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


# ----- the converter's output --------------------------------------------------------------
def scene_output() -> list[Derived]:
    """Everything the converter makes of a short run: walls from the map alone, then with the
    true maze; plans, an empty plan, odom (tf, trail), scans, info and collision events."""
    scene = FoxgloveScene()
    out: list[Derived] = []
    for k, (t, m) in enumerate(lockstep_run(25)):
        if k == 12:
            out += scene.set_maze(seed_maze().to_info())
        out += scene.on_message(t, m)
    out += scene.on_message(T.PLANNER, Plan(stamp_ns=2_600_000_001, status="no_path", path=[],
                                            next_x_m=0.5, next_y_m=0.5, planner="astar"))
    out += scene.on_message(T.EVENTS, Event(stamp_ns=2_600_000_002, kind="collision",
                                            source="sim", message="bump", x_m=1.0, y_m=2.0,
                                            cell=(1, 2)))
    return out


@pytest.fixture(scope="module")
def derived() -> list[Derived]:
    out = scene_output()
    assert set(Counter(d.channel for d in out)) == set(CHANNELS)
    return out


def test_every_converter_message_parses_into_foxglove_official_message(
        derived: list[Derived]) -> None:
    for d in derived:
        check_message(fx.schema_name(CHANNELS[d.channel]), d.data)


def test_the_check_catches_misspelt_missing_and_mistyped_fields(derived: list[Derived]) -> None:
    """The checks above would fail on the mistakes they are there for."""
    tf = next(d for d in derived if d.channel == "foxglove/tf")
    desc = official("foxglove.FrameTransform").DESCRIPTOR
    good = json.loads(tf.data)
    assert mismatches(good, desc) == []
    bad = dict(good, child_frame=good["child_frame_id"])
    del bad["child_frame_id"]
    assert sorted(mismatches(bad, desc)) == [
        "$.child_frame: not a field of foxglove.FrameTransform",
        "$.child_frame_id: missing (required by foxglove.FrameTransform)"]
    with pytest.raises(json_format.ParseError):
        json_format.ParseDict(to_proto_json(bad, desc), official("foxglove.FrameTransform")())
    assert mismatches(dict(good, translation={"x": 1.0, "y": "2", "z": 0.0}), desc) == [
        "$.translation.y: '2' is not a valid double"]
    assert mismatches(dict(good, timestamp={"sec": 1, "nanosec": 0}), desc) != []
    log = json.loads(next(d for d in derived if d.channel == "foxglove/log").data)
    log_desc = official("foxglove.Log").DESCRIPTOR
    assert mismatches(dict(log, line=1.0), log_desc) == ["$.line: 1.0 is not a valid fixed32"]
    assert mismatches(dict(log, level=9), log_desc) == [
        "$.level: 9 is not a valid foxglove.Log.Level"]


def test_values_survive_the_trip_into_the_official_messages(derived: list[Derived]) -> None:
    tf = next(d for d in derived if d.channel == "foxglove/tf" and d.stamp_ns > 0)
    pb = check_message("foxglove.FrameTransform", tf.data)
    assert pb.timestamp.ToNanoseconds() == tf.stamp_ns
    assert (pb.parent_frame_id, pb.child_frame_id) == ("map", "base_link")
    assert pb.rotation.z == pytest.approx(math.sin(math.pi / 4))
    log = next(d for d in derived if d.channel == "foxglove/log" and b"collision" in d.data)
    pb_log = check_message("foxglove.Log", log.data)
    assert pb_log.level == official("foxglove.Log").ERROR
    assert pb_log.timestamp.ToNanoseconds() == 2_600_000_002
    scan = check_message("foxglove.LaserScan",
                         next(d for d in derived if d.channel == "foxglove/scan").data)
    assert len(scan.ranges) == 36 and scan.end_angle > scan.start_angle
    walls = [check_message("foxglove.SceneUpdate", d.data) for d in derived
             if d.channel == "foxglove/walls"]
    ids = {e.id for w in walls for e in w.entities}
    assert {"walls/known", "walls/unknown", "cells"} <= ids
    assert all(c.size.z > 0 for w in walls for e in w.entities for c in e.cubes)
    plan = check_message("foxglove.SceneUpdate",
                         next(d for d in derived if d.channel == "foxglove/plan").data)
    (entity,) = plan.entities
    assert len(entity.lines[0].points) == 2 and len(entity.spheres) == 1
    assert entity.lines[0].type == official("foxglove.LinePrimitive").LINE_STRIP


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


# ----- the recorded channels -----------------------------------------------------------------
def test_recorded_foxglove_channels_carry_official_schema_names_and_messages(
        tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    w = BagWriter(path, namespace="bot")
    w.record_maze(seed_maze().to_info())
    for topic, msg in lockstep_run(20):
        w.record(topic.key("bot"), encode(msg))
    w.record(T.EVENTS.key("bot"), encode(Event(stamp_ns=2_000_000_000, kind="goal_reached",
                                               source="sim", message="goal")))
    w.finish()
    bag = read_bag(path)
    fox = {c.topic: c for c in bag.channels.values() if c.schema_name.startswith("foxglove.")}
    assert set(fox) == {f"bot/{c}" for c in CHANNELS}
    for topic, c in fox.items():
        assert c.schema_name == fx.schema_name(CHANNELS[topic.removeprefix("bot/")])
        assert (c.schema_encoding, c.message_encoding) == ("jsonschema", "json")
        official(c.schema_name)
    counts: Counter[str] = Counter()
    for m in bag.messages:
        if m.topic in fox:
            check_message(fox[m.topic].schema_name, m.data)
            counts[m.topic] += 1
    assert set(counts) == set(fox)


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


# ----- the layout ----------------------------------------------------------------------------
#: Foxglove's panel types (the part of a panel id before "!"): the Log panel keeps its legacy
#: type name "RosOut"; "Log!..." would be an unknown panel.
PANEL_TYPES = {"3D", "Plot", "RosOut"}
#: Foxglove's message-path grammar, the parts the layout uses: a topic (quoted, or
#: ``id(/id)*`` / ``(/id)+``) then ``.field`` elements.
_ID = r"[a-zA-Z0-9_]+"
_PATH = re.compile(rf'^(?:"(?P<quoted>[^"\\]*)"|(?P<plain>(?:{_ID})?(?:/{_ID})*))'
                   rf"(?P<fields>(?:\.{_ID})+)$")


def test_layout_panels_are_foxglove_panels_on_our_channels() -> None:
    from common.config import deploy_path
    from common.messages import VelocityCommand

    layout = json.loads(deploy_path("foxglove/layout.json").read_text())
    panels: dict[str, dict[str, Any]] = layout["configById"]
    assert {k.split("!", 1)[0] for k in panels} <= PANEL_TYPES, sorted(panels)
    ns = T.DEFAULT_NAMESPACE
    schema_of_topic = {f"{ns}/{c}": fx.schema_name(t) for c, t in CHANNELS.items()}
    (log_panel,) = [v for k, v in panels.items() if k.startswith("RosOut!")]
    assert schema_of_topic[log_panel["topicToRender"]] == "foxglove.Log"
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "map"
    assert three_d["followMode"] in ("follow-pose", "follow-position", "follow-none")
    for topic in three_d["topics"]:
        assert schema_of_topic[topic] in ("foxglove.SceneUpdate", "foxglove.LaserScan",
                                          "foxglove.PosesInFrame")
    for k, v in panels.items():
        if not k.startswith("Plot!"):
            continue
        for p in v["paths"]:
            m = _PATH.match(p["value"])
            assert m is not None, p["value"]
            topic = m["quoted"] if m["quoted"] is not None else m["plain"]
            assert topic == T.CMD_VEL.key(ns), p["value"]
            (field,) = m["fields"].lstrip(".").split(".")
            assert field in VelocityCommand.__struct_fields__
