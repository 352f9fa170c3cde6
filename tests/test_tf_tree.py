"""One frame tree for every output (common/frames.py): every frame a message of the recording
(raw mazebot channels and Foxglove channels) or of the ROS 2 mapping names is a frame of the
tree that the same output publishes, rooted at map; the tree's numbers are the simulator's.
And the ROS 2 PlanStatus carries every field of mazebot's Plan."""

from __future__ import annotations

import dataclasses
import io
import json
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from typing import Any

import pytest
from google.protobuf.message import Message
from mcap.reader import make_reader

from mazebot.common import frames as F
from mazebot.common.config import deploy_path, load_config
from mazebot.common.messages import Plan, encode
from mazebot.services.recorder.foxglove import burger_urdf
from mazebot.services.recorder.writer import BagWriter
from mazebot.services.ros2 import types as R
from mazebot.services.ros2.mapping import PLAN_STATUS_FIELDS, Converter, plan_status
from tests.recorder_samples import lockstep_run, seed_maze
from tests.test_foxglove_schemas import check_message

NS = "bot"
FRAME_FIELDS = ("frame_id", "parent_frame_id", "child_frame_id")


def reachable(edges: Iterable[tuple[str, str]], root: str = F.MAP) -> set[str]:
    """The frames connected to ``root`` through ``edges`` (parent, child)."""
    children: dict[str, set[str]] = {}
    for parent, child in edges:
        children.setdefault(parent, set()).add(child)
    seen, todo = {root}, [root]
    while todo:
        for c in children.get(todo.pop(), ()):
            if c not in seen:
                seen.add(c)
                todo.append(c)
    return seen


def check_tree(named: set[str], edges: set[tuple[str, str]], *, seen: set[str]) -> None:
    """Every named frame hangs off map in the published tree, which is common/frames.py's;
    ``seen``: frames the output's messages must have named (so the check had something)."""
    assert edges == set(F.TREE), edges
    assert len({child for _, child in edges}) == len(edges), "a frame with two parents"
    assert named - reachable(edges) == set(), (named, edges)
    assert seen <= named, named


def test_the_tree_s_numbers_are_the_simulator_s() -> None:
    from mazebot.sim import robot
    from mazebot.sim.config import SimConfig

    assert F.FRAMES == (F.MAP, F.ODOM, F.BASE_FOOTPRINT, F.BASE_LINK, F.SCAN)
    assert F.AXLE_HEIGHT_M == robot.AXLE_HEIGHT_M == robot.WHEEL_RADIUS_M
    sim = load_config(deploy_path("sim.toml"), SimConfig)
    assert F.SCAN_HEIGHT_M == sim.lidar_height_m == SimConfig().lidar_height_m
    heights = {j.child: j.z_m for j in F.FIXED}
    assert heights[F.BASE_LINK] + heights[F.SCAN] == pytest.approx(F.SCAN_HEIGHT_M)
    # The robot model is drawn in base_link: the URDF's root link.
    links = {el.get("name") for el in ET.fromstring(burger_urdf()).iter("link")}
    joined = {el.get("link") for el in ET.fromstring(burger_urdf()).iter("child")}
    assert links - joined == {F.BASE_LINK}


# ----- the recording (MCAP, what the live view sends too) -----------------------------------
def _pb_frames(msg: Message) -> Iterator[tuple[str, str]]:
    """(field, value) of every frame field in a protobuf message, nested ones included."""
    for field, value in msg.ListFields():
        if field.name in FRAME_FIELDS:
            yield field.name, value
        elif field.message_type is not None:
            for item in [value] if isinstance(value, Message) else value:
                yield from _pb_frames(item)


def _json_frames(value: Any) -> Iterator[str]:
    if isinstance(value, dict):
        for k, v in value.items():
            if k in FRAME_FIELDS and isinstance(v, str):
                yield v
            else:
                yield from _json_frames(v)
    elif isinstance(value, list):
        for v in value:
            yield from _json_frames(v)


def test_every_frame_a_recording_names_is_in_the_tree_it_publishes() -> None:
    """The recorder's writer on a synthetic lockstep run of every topic, with the true maze:
    the raw channels (JSON) and the Foxglove ones (protobuf, read with the official schemas)."""
    buf = io.BytesIO()
    w = BagWriter(buf, namespace=NS, metadata={})
    w.record_maze(seed_maze().to_info())
    for topic, msg in lockstep_run(30):
        w.record(topic.key(NS), encode(msg))
    w.finish()
    buf.seek(0)
    named: set[str] = set()
    edges: set[tuple[str, str]] = set()
    trees = 0
    for schema, channel, message in make_reader(buf).iter_messages():
        assert schema is not None
        if channel.message_encoding == "json":
            named.update(_json_frames(json.loads(message.data)))
            continue
        pb = check_message(schema.name, message.data)
        if schema.name == "foxglove.FrameTransforms":
            trees += 1
            tree = [(t.parent_frame_id, t.child_frame_id) for t in pb.transforms]
            assert set(tree) == set(F.TREE)  # the whole tree each time: seek anywhere
            assert {t.timestamp.ToNanoseconds() for t in pb.transforms} == {message.log_time}
            edges.update(tree)
        else:
            named.update(v for field, v in _pb_frames(pb) if field == "frame_id")
    assert trees == 30  # one per odometry
    # walls and plan in map, the robot model in base_link, the scan in base_scan
    check_tree(named, edges, seen={F.MAP, F.BASE_LINK, F.SCAN})


# ----- the ROS 2 mapping (bag export, --ros2 recorder, bridge) ------------------------------
def _ros_frames(msg: Any) -> Iterator[tuple[str, str]]:
    """(field, value) of every ``frame_id`` / ``child_frame_id`` in a rosbags message."""
    if isinstance(msg, list | tuple):
        for m in msg:
            yield from _ros_frames(m)
        return
    if not dataclasses.is_dataclass(msg):
        return
    for f in dataclasses.fields(msg):
        if f.name.startswith("__"):  # __msgtype__
            continue
        value = getattr(msg, f.name)
        if f.name in FRAME_FIELDS:
            yield f.name, value
        else:
            yield from _ros_frames(value)


@pytest.mark.parametrize("static_on_tf", [False, True], ids=["bag", "bridge"])
def test_every_frame_the_ros2_mapping_names_is_in_the_tree_it_publishes(
        static_on_tf: bool) -> None:
    """The bag (fixed joints once on /tf_static) and the bridge (the whole tree on every
    /tf, having no latched topic): every frame a message names, after a CDR round trip."""
    conv = Converter(namespace=NS, static_on_tf=static_on_tf)
    out = [] if static_on_tf else [conv.tf_static()]
    out += conv.convert(seed_maze().to_info())
    for _topic, msg in lockstep_run(30):
        out += conv.convert(msg)
    named: set[str] = set()
    edges: set[tuple[str, str]] = set()
    for m in out:
        msg = R.deserialize(m.cdr(), m.typename)
        if m.typename == R.TF_MESSAGE:
            tree = {(t.header.frame_id, t.child_frame_id) for t in msg.transforms}
            if m.topic == "/tf":
                assert (F.ODOM, F.BASE_FOOTPRINT) in tree
                assert (tree == set(F.TREE)) is static_on_tf
            edges |= tree
            continue
        named.update(v for _field, v in _ros_frames(msg))
    assert {m.topic for m in out} >= {"/bot/odom", "/bot/scan", "/bot/plan", "/bot/walls",
                                      "/bot/wall_map", "/bot/maze", "/bot/plan_status"}
    # plans, maps and walls in map, odometry from odom to base_footprint, scans in base_scan
    check_tree(named, edges, seen={F.MAP, F.ODOM, F.BASE_FOOTPRINT, F.SCAN})


# ----- PlanStatus: every field of Plan ------------------------------------------------------
def test_plan_status_carries_every_field_of_plan() -> None:
    ros_fields = {f.name for f in dataclasses.fields(R.typestore().types[R.PLAN_STATUS])
                  if not f.name.startswith("__")}  # __msgtype__
    assert set(PLAN_STATUS_FIELDS) == set(Plan.__struct_fields__)
    assert set(PLAN_STATUS_FIELDS.values()) == ros_fields
    plan = Plan(stamp_ns=12_300_000_000, status="exploring", path=[(2, 1), (3, 1)],
                next_x_m=3.5, next_y_m=1.5, planner="floodfill", cell=(2, 1), map_version=7,
                replans=3, diagonal=True, arrived=(1, 1), phase="speed_run", from_x_m=2.5,
                from_y_m=1.5)
    other = Plan(stamp_ns=0, status="reached", path=[], next_x_m=0.0, next_y_m=0.0,
                 planner="seed")
    assert [f for f in Plan.__struct_fields__ if getattr(plan, f) == getattr(other, f)] == []
    ps = R.deserialize(R.serialize(plan_status(plan)), R.PLAN_STATUS)
    assert ps.header.stamp.sec * 1_000_000_000 + ps.header.stamp.nanosec == plan.stamp_ns
    assert ps.header.frame_id == F.MAP
    assert (ps.status, ps.planner, ps.phase) == ("exploring", "floodfill", "speed_run")
    assert [(c.x, c.y) for c in ps.path] == [(2, 1), (3, 1)]
    assert ((ps.cell.x, ps.cell.y), (ps.arrived.x, ps.arrived.y)) == ((2, 1), (1, 1))
    assert (ps.map_version, ps.replans, ps.diagonal) == (7, 3, True)
    assert (ps.next_waypoint.x, ps.next_waypoint.y, ps.next_waypoint.z) == (3.5, 1.5, 0.0)
    assert (ps.from_waypoint.x, ps.from_waypoint.y, ps.from_waypoint.z) == (2.5, 1.5, 0.0)
