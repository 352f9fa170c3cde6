"""The Foxglove channels (recording and live view) and the Foxglove layout that shows them.

Every Foxglove message the converter (:mod:`services.recorder.foxglove`) produces, and every
``foxglove.*`` channel the recorder writes to MCAP, passes the check against Foxglove's
official schemas (:func:`tests.test_foxglove_schemas.check_message`); the status channel
validates against its JSON Schema. The layout ``deploy/foxglove/layout.json`` uses Foxglove
panel types on channels the recording has.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from mazebot.common import topics as T
from mazebot.common.messages import Event, LaserScan, Plan, encode
from mazebot.common.recording import read_bag
from mazebot.services.recorder.foxglove import (
    CHANNELS,
    Derived,
    FoxgloveScene,
    RunStatus,
    channel_schema,
)
from mazebot.services.recorder.writer import BagWriter
from tests.recorder_samples import lockstep_run, seed_maze, validate
from tests.test_foxglove_schemas import check_message, official


def check_derived(d: Derived) -> Any:
    """One derived message checked against its channel's official schema (protobuf) or
    JSON Schema (status); returns the parsed message (a protobuf message or a dict)."""
    s = channel_schema(d.channel)
    if s.encoding == "protobuf":
        return check_message(s.name, d.data)
    validate(s.data, d.data)
    return json.loads(d.data)


# ----- the converter's output --------------------------------------------------------------
def scene_output() -> list[Derived]:
    """Everything the converter makes of a short run: walls from the map alone, then with the
    true maze; plans, an empty plan, odom (tf, robot, trail), scans, info and collision
    events."""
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


def test_every_converter_message_passes_the_official_schema(derived: list[Derived]) -> None:
    for d in derived:
        check_derived(d)


def test_values_survive_the_trip_into_the_official_messages(derived: list[Derived]) -> None:
    tf = next(d for d in derived if d.channel == "foxglove/tf" and d.stamp_ns > 0)
    tree = {(t.parent_frame_id, t.child_frame_id): t for t in
            check_message("foxglove.FrameTransforms", tf.data).transforms}
    assert list(tree) == [("map", "odom"), ("odom", "base_footprint"),
                          ("base_footprint", "base_link"), ("base_link", "base_scan")]
    assert all(t.timestamp.ToNanoseconds() == tf.stamp_ns for t in tree.values())
    pb = tree["odom", "base_footprint"]  # the odometry
    assert pb.rotation.z == pytest.approx(math.sin(math.pi / 4))
    assert pb.rotation.w == pytest.approx(math.cos(math.pi / 4))
    assert pb.translation.z == 0.0
    # base_link: the wheel axle; base_scan: the LIDAR's rays, 0.17 m above the floor
    assert tree["base_footprint", "base_link"].translation.z == pytest.approx(0.033)
    assert tree["base_link", "base_scan"].translation.z == pytest.approx(0.17 - 0.033)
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
    assert all(c.pose.orientation.w == 1.0 for w in walls for e in w.entities for c in e.cubes)
    plan = check_message("foxglove.SceneUpdate",
                         next(d for d in derived if d.channel == "foxglove/plan").data)
    (entity,) = plan.entities
    assert len(entity.lines[0].points) == 2 and len(entity.spheres) == 1
    assert entity.lines[0].type == official("foxglove.LinePrimitive").LINE_STRIP


def test_the_robot_is_drawn_from_the_urdf(derived: list[Derived]) -> None:
    """burger.urdf: a 0.105 m x 0.14 m body cylinder, two wheels lying sideways at y = +-0.08
    and the caster sphere; frame-locked to base_link, sent once."""
    robots = [d for d in derived if d.channel == "foxglove/robot"]
    assert len(robots) == 1
    (entity,) = check_message("foxglove.SceneUpdate", robots[0].data).entities
    assert (entity.frame_id, entity.frame_locked) == ("base_link", True)
    body = [c for c in entity.cylinders if c.size.x == pytest.approx(0.21)]
    wheels = [c for c in entity.cylinders if c.size.x == pytest.approx(0.066)]
    assert len(body) == 1 and body[0].size.z == pytest.approx(0.14)
    assert body[0].pose.position.z == pytest.approx(0.08)
    assert sorted(round(w.pose.position.y, 3) for w in wheels) == [-0.08, 0.08]
    for w in wheels:  # rolled -90 degrees about x: the cylinder's axis along y
        q = w.pose.orientation
        assert (q.x, q.w) == (pytest.approx(-math.sin(0.7854)), pytest.approx(math.cos(0.7854)))
    (caster,) = entity.spheres
    assert caster.pose.position.x == pytest.approx(-0.081)
    assert len(entity.arrows) == 1


def test_rays_with_no_return_are_not_drawn() -> None:
    scene = FoxgloveScene()
    ranges = [1.0, 4.5, 3.5, 0.2]  # 4.5 = range_max + 1: no return
    (d,) = scene.on_message(T.SCAN, LaserScan(
        stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=0.1, range_min_m=0.12,
        range_max_m=3.5, ranges_m=ranges))
    pb = check_message("foxglove.LaserScan", d.data)
    assert list(pb.ranges[:1]) == [1.0] and math.isinf(pb.ranges[1]) and pb.ranges[1] > 0
    assert list(pb.ranges[2:]) == [3.5, 0.2]


def test_status_carries_plan_status_moves_and_cross_track() -> None:
    """The status channel: the cross-track error from the segment between the last two
    waypoints (as the run's summary computes it), the controller's errors, the moves."""
    from mazebot.common.messages import Odometry, VelocityCommand

    scene = FoxgloveScene()

    def tick(k: int, x: float, y: float, wp: tuple[float, float], arrived: tuple[int, int]
             ) -> dict[str, Any]:
        s = k * 100_000_000
        scene.on_message(T.ODOM, Odometry(stamp_ns=s, x_m=x, y_m=y, yaw_rad=0.0))
        scene.on_message(T.CMD_VEL, VelocityCommand(stamp_ns=s - 1, linear_mps=0.1,
                                                    angular_radps=0.0, distance_error_m=0.25,
                                                    heading_error_rad=-0.5))
        out = scene.on_message(T.PLANNER, Plan(stamp_ns=s, status="exploring",
                                               path=[(0, 0), (1, 0)], next_x_m=wp[0],
                                               next_y_m=wp[1], planner="astar",
                                               arrived=arrived))
        (st,) = [d for d in out if d.channel == "foxglove/status"]
        return check_derived(st)  # type: ignore[no-any-return]

    first = tick(0, 0.5, 0.5, (0.5, 0.5), (0, 0))
    assert first["cross_track_m"] == 0.0 and first["moves"] == 0  # one waypoint: no segment
    later = tick(1, 1.0, 0.6, (1.5, 0.5), (0, 0))  # segment (0.5, 0.5)-(1.5, 0.5)
    assert later["cross_track_m"] == pytest.approx(0.1)
    assert (later["distance_error_m"], later["heading_error_rad"]) == (0.25, -0.5)
    moved = tick(2, 1.5, 0.5, (1.5, 0.5), (1, 0))
    assert moved["moves"] == 1 and moved["arrived"] == [1, 0] and moved["status"] == "exploring"
    assert set(moved) == set(RunStatus.__struct_fields__)


# ----- the recorded channels -----------------------------------------------------------------
def _recording(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    w = BagWriter(path, namespace="bot")
    w.record_maze(seed_maze().to_info())
    for topic, msg in lockstep_run(20):
        w.record(topic.key("bot"), encode(msg))
    w.record(T.EVENTS.key("bot"), encode(Event(stamp_ns=2_000_000_000, kind="goal_reached",
                                               source="sim", message="goal")))
    w.finish()
    return path


def test_recorded_foxglove_channels_carry_official_schemas_and_messages(
        tmp_path: Path) -> None:
    bag = read_bag(_recording(tmp_path))
    fox = {c.topic: c for c in bag.channels.values() if "/foxglove/" in c.topic}
    assert set(fox) == {f"bot/{c}" for c in CHANNELS}
    for key, c in fox.items():
        s = channel_schema(key.removeprefix("bot/"))
        assert (c.schema_name, c.schema_encoding, c.message_encoding) == (
            s.name, s.encoding, s.message_encoding)
        if s.encoding == "protobuf":
            official(c.schema_name)
    counts: Counter[str] = Counter()
    for m in bag.messages:
        if m.topic in fox:
            check_derived(Derived(m.topic.removeprefix("bot/"), m.log_time_ns, m.data))
            counts[m.topic] += 1
    assert set(counts) == set(fox)


# ----- the layout ----------------------------------------------------------------------------
#: Foxglove's panel types (the part of a panel id before "!"): the Log panel keeps its legacy
#: type name "RosOut"; "Log!..." would be an unknown panel.
PANEL_TYPES = {"3D", "Plot", "RosOut", "RawMessages"}
#: Foxglove's message-path grammar, the parts the layout uses: a topic (quoted, or
#: ``id(/id)*`` / ``(/id)+``) then ``.field`` elements.
_ID = r"[a-zA-Z0-9_]+"
_PATH = re.compile(rf'^(?:"(?P<quoted>[^"\\]*)"|(?P<plain>(?:{_ID})?(?:/{_ID})*))'
                   rf"(?P<fields>(?:\.{_ID})+)$")


def panel_ids(node: object) -> set[str]:
    """The panel ids a layout's split tree (``layout["layout"]``) places."""
    if isinstance(node, str):
        return {node}
    assert isinstance(node, dict)
    return panel_ids(node["first"]) | panel_ids(node["second"])


def layout_topics() -> dict[str, set[str]]:
    """Every topic the layout names -> the fields it reads of it (empty: the whole message)."""
    from mazebot.common.config import deploy_path

    layout = json.loads(deploy_path("foxglove/layout.json").read_text())
    panels: dict[str, dict[str, Any]] = layout["configById"]
    out: dict[str, set[str]] = {}
    for k, v in panels.items():
        kind = k.split("!", 1)[0]
        if kind == "3D":
            for topic in v["topics"]:
                out.setdefault(topic, set())
        elif kind == "RosOut":
            out.setdefault(v["topicToRender"], set())
        elif kind == "RawMessages":
            out.setdefault(v["topicPath"], set())
        elif kind == "Plot":
            for p in v["paths"]:
                m = _PATH.match(p["value"])
                assert m is not None, p["value"]
                topic = m["quoted"] if m["quoted"] is not None else m["plain"]
                out.setdefault(topic, set()).add(m["fields"].lstrip("."))
    return out


def test_layout_panels_are_foxglove_panels_on_recorded_channels(tmp_path: Path) -> None:
    from mazebot.common.config import deploy_path

    layout = json.loads(deploy_path("foxglove/layout.json").read_text())
    panels: dict[str, dict[str, Any]] = layout["configById"]
    assert {k.split("!", 1)[0] for k in panels} <= PANEL_TYPES, sorted(panels)
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "map" and three_d["fixedFrame"] == "map"
    bag = read_bag(_recording(tmp_path))
    schema_of = {c.topic: c.schema_name for c in bag.channels.values()}
    fields_of = {"mazebot.VelocityCommand": "VelocityCommand", "mazebot.RunStatus": "RunStatus"}
    from mazebot.common import messages

    wanted = layout_topics()
    assert {"bot/foxglove/robot", "bot/foxglove/status", "bot/foxglove/tf"} & set(wanted)
    for topic, fields in wanted.items():
        assert topic in schema_of, f"layout names {topic}, not in the recording"
        name = schema_of[topic]
        if topic in three_d["topics"]:
            assert name in ("foxglove.SceneUpdate", "foxglove.LaserScan",
                            "foxglove.PosesInFrame")
        for f in fields:
            typ = RunStatus if name == "mazebot.RunStatus" else getattr(messages,
                                                                        fields_of[name])
            assert f in typ.__struct_fields__, f"{topic}.{f}"
    plotted = {f for fs in wanted.values() for f in fs}
    assert {"distance_error_m", "heading_error_rad", "cross_track_m"} <= plotted

    assert panel_ids(layout["layout"]) == set(panels)
