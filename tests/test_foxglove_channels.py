"""The recorder's Foxglove channels and the Foxglove layout that shows them.

Every Foxglove message the converter (:mod:`services.recorder.foxglove`) produces, and every
``foxglove.*`` channel the recorder writes to MCAP, passes the check against Foxglove's
official descriptors (:func:`tests.test_foxglove_schemas.check_message`: strict field walk,
then ``json_format.ParseDict``); the check itself is shown to catch misspelt, missing and
mistyped fields. The layout ``deploy/foxglove/layout.json`` uses Foxglove panel types on our
channels and message paths.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from google.protobuf import json_format
from mazebot.common import topics as T
from mazebot.common.messages import Event, Plan, encode
from mazebot.services.recorder import fxtypes as fx
from mazebot.services.recorder.foxglove import CHANNELS, Derived, FoxgloveScene
from mazebot.services.recorder.reader import read_bag
from mazebot.services.recorder.writer import BagWriter

from tests.recorder_samples import lockstep_run, seed_maze
from tests.test_foxglove_schemas import check_message, mismatches, official, to_proto_json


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
    for key, c in fox.items():
        assert c.schema_name == fx.schema_name(CHANNELS[key.removeprefix("bot/")])
        assert (c.schema_encoding, c.message_encoding) == ("jsonschema", "json")
        official(c.schema_name)
    counts: Counter[str] = Counter()
    for m in bag.messages:
        if m.topic in fox:
            check_message(fox[m.topic].schema_name, m.data)
            counts[m.topic] += 1
    assert set(counts) == set(fox)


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
    from mazebot.common.config import deploy_path
    from mazebot.common.messages import VelocityCommand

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
