"""ROS 2: a run exported to rosbag2 and read back with rosbags' AnyReader (its type store
built from the bag, each type's hash checked against Jazzy's own definitions), the
recorder's --ros2 form, and the bridge: mazebot as ROS 2 topics (observe) and a ROS 2
robot driving range detection, planner and controller (robot mode), its odometry and scans
played from a recorded run as CDR encoded here with rosbags, its Twist commands decoded
with rosbags."""

from __future__ import annotations

import math
import queue
import threading
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import (
    WALL,
    Event,
    LaserScan,
    MazeInfo,
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
    decode,
)
from mazebot.common.recording import read_bag
from tests.helpers import mazebot_cmd, start_process
from tests.test_pipeline import memory_run

REPO = Path(__file__).resolve().parent.parent
MSG_DIR = REPO / "deploy" / "ros2" / "mazebot_msgs" / "msg"

# A maze with a replan (the wall east of (1, 0) is found there) and a row long enough for
# rays with no return (4.5 m > the LIDAR's 3.5 m).
MAZE = """\
o---o---o---o---o---o
|                   |
o   o   o   o---o   o
| S     |         G |
o---o---o---o---o---o
"""


def jazzy() -> Typestore:
    """A type store of this test's own: Jazzy's standard types and mazebot_msgs parsed
    from the repository's .msg files (not the code under test)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for p in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"mazebot_msgs/msg/{p.stem}"))
    ts.register(types)
    return ts


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One recorded in-memory run of MAZE (seed planner, cell sensing, lockstep)."""
    d = tmp_path_factory.mktemp("ros2run")
    (d / "maze.txt").write_text(MAZE)
    outcome, _, s = memory_run(d / "run", maze=str(d / "maze.txt"))
    assert outcome == "reached", s
    return d / "run"


@pytest.fixture(scope="module")
def exported(run_dir: Path) -> Path:
    """The run exported by ``mazebot bag export --ros2`` (the command's entry point, in this
    process)."""
    from mazebot.common.cli import main

    out = run_dir.parent / "bag"
    assert main(["bag", "export", "--ros2", str(run_dir / "run.mcap"), str(out)]) == 0
    return out


def recorded(run: Path) -> dict[str, list[Any]]:
    """The recording's messages by topic name (the maze as ``maze``), in file order."""
    bag = read_bag(run / "run.mcap")
    out: dict[str, list[Any]] = {}
    for m in bag.messages:
        if m.topic == T.MAZE.key("bot"):
            out.setdefault("maze", []).append(decode(m.data, MazeInfo))
            continue
        t = T.topic_for_key(m.topic, "bot")
        if t is not None and t.type in (Odometry, LaserScan, VelocityCommand, Plan, WallMap,
                                        Event):
            out.setdefault(t.name, []).append(decode(m.data, t.type))
    return out


def read_ros_bag(path: Path) -> tuple[dict[str, str], dict[str, list[Any]]]:
    """(topic -> type, topic -> messages) read with rosbags' AnyReader."""
    store = jazzy()
    msgs: dict[str, list[Any]] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c in reader.connections:
            # The bag's definitions are Jazzy's, exactly (ros2 bag play checks the hash).
            assert c.digest == store.hash_rihs01(c.msgtype), c.msgtype
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            msgs.setdefault(conn.topic, []).append((t_ns, msg))
    return types, {k: [m for _, m in v] for k, v in msgs.items()} | {
        f"{k}@t": [t for t, _ in v] for k, v in msgs.items()}


def ns_of(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def yaw(q: Any) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


@pytest.mark.slow
def test_export_reads_back_with_rosbags_standard_types_counts_and_values(
        run_dir: Path, exported: Path) -> None:
    out = exported
    assert (out / "metadata.yaml").exists(), list(out.iterdir())
    with open(out / "bag.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}

    rec = recorded(run_dir)
    types, got = read_ros_bag(out)
    # The true maze is in a recording when the recorder's ask reached the simulator in
    # time (a short run can end first); the recorder test below serves it for sure.
    has_maze = "maze" in rec
    assert types == {
        "/bot/odom": "nav_msgs/msg/Odometry", "/bot/scan": "sensor_msgs/msg/LaserScan",
        "/bot/cmd_vel": "geometry_msgs/msg/Twist", "/bot/plan": "nav_msgs/msg/Path",
        "/bot/plan_status": "mazebot_msgs/msg/PlanStatus",
        "/bot/wall_map": "mazebot_msgs/msg/WallMap",
        "/bot/walls": "visualization_msgs/msg/MarkerArray", "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage", "/rosout": "rcl_interfaces/msg/Log"
    } | ({"/bot/maze": "mazebot_msgs/msg/MazeInfo"} if has_maze else {})
    counts = {k: len(v) for k, v in got.items() if "@" not in k}
    assert counts["/bot/odom"] == counts["/tf"] == len(rec["odom"])
    assert counts["/bot/scan"] == len(rec["scan"])
    assert counts["/bot/cmd_vel"] == len(rec["cmd_vel"])
    assert counts["/bot/plan"] == counts["/bot/plan_status"] == len(rec["planner"])
    assert counts["/bot/wall_map"] == len(rec["obstacles"])
    assert counts["/rosout"] == len(rec["events"]) > 0
    assert counts["/tf_static"] == 1
    assert counts["/bot/walls"] == has_maze + len({m.version for m in rec["obstacles"]})

    # Odometry: odom -> base_footprint, the pose and twist as recorded, stamps as times.
    assert got["/bot/odom@t"] == [m.stamp_ns for m in rec["odom"]]
    for o, m in zip(got["/bot/odom"], rec["odom"], strict=True):
        assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_footprint")
        assert ns_of(o.header.stamp) == m.stamp_ns
        p = o.pose.pose
        assert (p.position.x, p.position.y) == (m.x_m, m.y_m)
        assert abs(math.remainder(yaw(p.orientation) - m.yaw_rad, math.tau)) < 1e-9
        assert (o.twist.twist.linear.x, o.twist.twist.angular.z) == (m.v_mps, m.w_radps)
    tf = got["/tf"][-1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_footprint")
    assert tf.transform.translation.x == rec["odom"][-1].x_m
    static = {(t.header.frame_id, t.child_frame_id) for t in got["/tf_static"][0].transforms}
    assert static == {("map", "odom"), ("base_footprint", "base_link"),
                      ("base_link", "base_scan")}

    # Scans: no return is +inf (REP-117), every other range as recorded (float32).
    infs = 0
    for s, m in zip(got["/bot/scan"], rec["scan"], strict=True):
        assert s.header.frame_id == "base_scan" and ns_of(s.header.stamp) == m.stamp_ns
        want = np.array(m.ranges_m, dtype=np.float64)
        none = want > m.range_max_m
        assert np.all(np.isposinf(s.ranges[none])) and np.all(np.isfinite(s.ranges[~none]))
        np.testing.assert_allclose(s.ranges[~none], want[~none], rtol=1e-6)
        assert math.isclose(s.angle_min, m.angle_min_rad, abs_tol=1e-6)
        assert math.isclose(s.angle_increment, m.angle_increment_rad, rel_tol=1e-6)
        assert (s.range_min, s.range_max) == pytest.approx((m.range_min_m, m.range_max_m))
        infs += int(none.sum())
    assert infs > 0, "the maze has rays with no return: none seen"

    # Commands, plans, maps, events.
    for tw, m in zip(got["/bot/cmd_vel"], rec["cmd_vel"], strict=True):
        assert (tw.linear.x, tw.angular.z) == (m.linear_mps, m.angular_radps)
    assert any(tw.linear.x > 0.1 for tw in got["/bot/cmd_vel"]), "the robot never drove"
    for path, status, m in zip(got["/bot/plan"], got["/bot/plan_status"], rec["planner"],
                               strict=True):
        assert path.header.frame_id == "map" and ns_of(path.header.stamp) == m.stamp_ns
        assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == \
            [(i + 0.5, j + 0.5) for i, j in m.path]
        assert status.status == m.status
        assert [(c.x, c.y) for c in status.path] == [tuple(c) for c in m.path]
        assert (status.arrived.x, status.arrived.y) == tuple(m.arrived)
        assert (status.next_waypoint.x, status.next_waypoint.y) == (m.next_x_m, m.next_y_m)
    assert len({tuple(map(tuple, m.path)) for m in rec["planner"]}) > 3, "no replan to check"
    assert got["/bot/plan_status"][-1].status == "reached"
    last_map, wm = rec["obstacles"][-1], got["/bot/wall_map"][-1]
    assert wm.h_walls.tolist() == last_map.h_walls and wm.version == last_map.version
    assert wm.v_walls.tolist() == last_map.v_walls
    markers = {(mk.ns, mk.id): mk for mk in got["/bot/walls"][-1].markers}
    n_walls = last_map.h_walls.count(WALL) + last_map.v_walls.count(WALL)
    assert len(markers["walls", 0].points) + len(markers["walls", 1].points) == n_walls
    logs = got["/rosout"]
    assert [lg.name for lg in logs] == [e.source for e in rec["events"]]
    assert any(lg.msg.startswith("goal_reached") and lg.level == 20 for lg in logs)


@pytest.mark.slow
def test_recorder_ros2_writes_the_same_bag_as_the_export(run_dir: Path, exported: Path,
                                                         tmp_path: Path) -> None:
    from mazebot.common.config import load_config
    from mazebot.services.recorder import node as recorder_node

    router = MemoryRouter()
    cfg = msgspec.structs.replace(load_config(REPO / "deploy" / "recorder.toml",
                                              recorder_node.RecorderConfig), ros2=True)
    stop = StopFlag()
    rbus = MemoryBus(router, "recorder", namespace="bot")
    result: list[int] = []
    th = threading.Thread(target=lambda: result.append(recorder_node.record(
        rbus, cfg, tmp_path / "live", stop=stop, announce=False)), daemon=True)
    probe = MemoryBus(router, "pytest", namespace="bot")
    maze = MazeInfo(stamp_ns=0, name="t", width=2, height=1, cell_size_m=1.0,
                    h_walls=[1, 1, 1, 1], v_walls=[1, 0, 1], start=(0, 0), goals=[(1, 0)])
    probe.serve(T.MAZE, lambda: maze)  # standing in for the simulator's queryable
    th.start()
    assert not probe.wait_alive(["recorder"], timeout_s=10), "the recorder never came up"
    bag = read_bag(run_dir / "run.mcap")
    sent = 0
    for m in bag.messages:  # the run's bus traffic again, bytes as recorded
        if T.topic_for_key(m.topic, "bot") is not None:
            probe.put_raw(m.topic, m.data)
            sent += 1
    stop.set()
    th.join(timeout=30)
    assert result == [0], "the recorder did not stop cleanly"
    live = read_ros_bag(tmp_path / "live")
    export = read_ros_bag(exported)
    skip = {"/bot/maze", "/bot/walls"}  # the true maze: served here, maybe not in the run
    (m0,) = live[1]["/bot/maze"]
    assert (m0.name, m0.width, m0.height, m0.v_walls.tolist(), (m0.start.x, m0.goals[0].x)) \
        == ("t", 2, 1, [1, 0, 1], (0, 1))
    truth = [mk for mk in live[1]["/bot/walls"][-1].markers if mk.ns == "maze"]
    assert [len(mk.points) for mk in truth] == [4, 2], "maze walls: 4 horizontal, 2 vertical"
    count = {k: len(v) for k, v in live[1].items() if "@" not in k and k not in skip}
    assert count == {k: len(v) for k, v in export[1].items()
                     if "@" not in k and k not in skip}
    assert live[1]["/bot/odom@t"] == export[1]["/bot/odom@t"]
    assert count["/bot/odom"] > 100 and sent > 500


@pytest.mark.slow
def test_a_killed_ros2_recording_keeps_what_was_flushed_and_reindexes_to_a_complete_bag(
        run_dir: Path, exported: Path, tmp_path: Path) -> None:
    """The recorder flushes before each acknowledgement. The bag folder as it is on disk
    right after a flush (what a SIGKILL then leaves: no metadata.yaml, no index) holds every
    message written so far; ``mazebot bag reindex`` makes a complete bag of it."""
    import shutil

    from mazebot.common.cli import main
    from mazebot.services.ros2.bag import Ros2BagWriter

    w = Ros2BagWriter(tmp_path / "live", namespace="bot")
    msgs = [m for m in read_bag(run_dir / "run.mcap").messages
            if T.topic_for_key(m.topic, "bot") is not None]
    half = len(msgs) // 2
    for m in msgs[:half]:
        w.record(m.topic, m.data)
    w.flush()
    written = dict(w.counts)
    shutil.copytree(tmp_path / "live", tmp_path / "killed")  # the disk at a SIGKILL
    for m in msgs[half:]:
        w.record(m.topic, m.data)
    w.finish()
    assert not (tmp_path / "killed" / "metadata.yaml").exists()
    with pytest.raises(Exception):  # noqa: B017 - whatever rosbags raises: it is unreadable
        read_ros_bag(tmp_path / "killed")

    assert main(["bag", "reindex", str(tmp_path / "killed"), "--out",
                 str(tmp_path / "fixed")]) == 0
    types, fixed = read_ros_bag(tmp_path / "fixed")
    counts = {k: len(v) for k, v in fixed.items() if "@" not in k}
    assert counts == written, "every message written before the flush, and only those"
    export = read_ros_bag(exported)[1]
    n = counts["/bot/odom"]
    assert n > 100 and fixed["/bot/odom@t"] == export["/bot/odom@t"][:n]
    assert types == {t: ty for t, ty in read_ros_bag(exported)[0].items() if t in types}
    assert main(["bag", "reindex", str(tmp_path / "killed"), "--out",
                 str(tmp_path / "fixed")]) == 2, "an existing --out is refused"


# ----- the bridge ------------------------------------------------------------------------
OFFSET_NS = 1_765_000_000 * 1_000_000_000  # a robot's clock: ROS time, not t = 0
MAZE_IN_ODOM = (-0.5, -0.5, 0.3)  # booted at the start cell's centre, heading 0.3 rad


def robot_odom(ts: Typestore, m: Odometry) -> bytes:
    """The recorded pose as a real robot's nav_msgs/msg/Odometry: in its odom frame."""
    x0, y0, th = MAZE_IN_ODOM
    c, s = math.cos(th), math.sin(th)
    x, y, a = x0 + c * m.x_m - s * m.y_m, y0 + s * m.x_m + c * m.y_m, m.yaw_rad + th
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](*divmod(m.stamp_ns + OFFSET_NS, 10 ** 9))
    vec = t["geometry_msgs/msg/Vector3"]
    msg = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
        child_frame_id="base_footprint",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x, y, 0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(a / 2),
                                                             math.cos(a / 2))),
            covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](vec(m.v_mps, 0.0, 0.0),
                                               vec(0.0, 0.0, m.w_radps)),
            covariance=np.zeros(36)))
    return bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def robot_scan(ts: Typestore, m: LaserScan) -> bytes:
    """The recorded scan as a real robot's: no return as +inf, stamped on its clock."""
    t = ts.types
    r = np.array(m.ranges_m, dtype=np.float32)
    r[np.array(m.ranges_m) > m.range_max_m] = np.inf
    n = len(r)
    msg = t["sensor_msgs/msg/LaserScan"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](*divmod(m.stamp_ns + OFFSET_NS - 3_000_000,
                                                           10 ** 9)),
            frame_id="base_scan"),
        angle_min=m.angle_min_rad, angle_max=m.angle_min_rad + (n - 1) * m.angle_increment_rad,
        angle_increment=m.angle_increment_rad, time_increment=0.0, scan_time=0.2,
        range_min=m.range_min_m, range_max=m.range_max_m, ranges=r,
        intensities=np.zeros(0, dtype=np.float32))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))


def bridge_config(**robot: Any) -> Any:
    from mazebot.services.ros2.config import BridgeConfig, RobotConfig

    x, y, th = MAZE_IN_ODOM
    return BridgeConfig(mode="robot", key_prefix="ros2", robot=RobotConfig(
        **({"width": 5, "height": 2, "start": (0, 0), "goals": [(4, 0)], "maze_x_m": x,
            "maze_y_m": y, "maze_yaw_rad": th, "sensing": "cell", "planner": "seed"}
           | robot)))


def test_robot_mode_replays_a_run_from_ros2_cdr_and_drives_with_twist(run_dir: Path) -> None:
    from mazebot.services.ros2.bridge import RobotStack

    rec = recorded(run_dir)
    ts = jazzy()
    router = MemoryRouter()
    stack = RobotStack(bridge_config(), lambda name: MemoryBus(router, name, namespace="bot"))
    stack.start()
    probe = MemoryBus(router, "pytest", namespace="bot")
    twists: list[bytes] = []
    probe.subscribe_raw("ros2/cmd_vel", lambda _k, data, _ts: twists.append(data))
    probe.subscribe_many((T.PLANNER, T.CMD_VEL, T.ODOM), ordered=False)
    # The robot: each scan as it came (before its odometry), then the odometry.
    scans = {s.stamp_ns: s for s in rec["scan"]}
    odoms = list({o.stamp_ns: o for o in rec["odom"]}.values())  # re-sent ticks once
    probe.put_raw("ros2/odom", b"\x00\x01 not cdr")  # dropped, counted; the bridge goes on
    for o in odoms:
        if o.stamp_ns in scans:
            probe.put_raw("ros2/scan", robot_scan(ts, scans[o.stamp_ns]))
        probe.put_raw("ros2/odom", robot_odom(ts, o))
        stack.drain()
    assert stack.bridge is not None
    assert dict(stack.bridge.counters.rejected) == {"ros2/odom": 1}
    plans: list[Plan] = []
    cmds: list[VelocityCommand] = []
    poses: list[Odometry] = []
    while not probe.inbox.empty():
        topic, msg = probe.inbox.get_nowait()
        {"planner": plans, "cmd_vel": cmds, "odom": poses}[topic.name].append(msg)
    # The robot's odometry, placed in the maze: the recorded poses again.
    assert len(poses) == len(odoms)
    for p, o in zip(poses, odoms, strict=True):
        assert (p.x_m, p.y_m, p.v_mps) == pytest.approx((o.x_m, o.y_m, o.v_mps), abs=1e-9)
        assert abs(math.remainder(p.yaw_rad - o.yaw_rad, math.tau)) < 1e-9
    # One Twist per odometry, the controller's commands, decoded with rosbags.
    assert len(twists) == len(cmds) == len(odoms)
    decoded = [ts.deserialize_cdr(b, "geometry_msgs/msg/Twist") for b in twists]
    assert [(t.linear.x, t.angular.z) for t in decoded] == \
        [(c.linear_mps, c.angular_radps) for c in cmds]
    assert max(t.linear.x for t in decoded) > 0.1, "the robot was never driven forward"
    assert [c.stamp_ns - OFFSET_NS for c in cmds] == [o.stamp_ns for o in odoms]
    # The plans follow the recorded run's: the same cells arrived at, the same paths in the
    # same order (realtime answers odometry k with the map of k-1, so a replan may show one
    # tick later, with a one-tick plan in between), the goal reached in the same cell.
    def distinct(seq: list[Any]) -> list[Any]:
        return [x for i, x in enumerate(seq) if i == 0 or x != seq[i - 1]]

    want = [p for p in rec["planner"]]
    assert distinct([tuple(p.arrived) for p in plans]) == \
        distinct([tuple(p.arrived) for p in want])
    got_paths = distinct([tuple(map(tuple, p.path)) for p in plans])
    want_paths = distinct([tuple(map(tuple, p.path)) for p in want])
    it = iter(got_paths)
    assert all(any(g == w for g in it) for w in want_paths), (want_paths, got_paths)
    assert len(got_paths) <= len(want_paths) + 2, got_paths
    assert plans[-1].status == "reached" and tuple(plans[-1].cell) == (4, 0)


def test_observe_mode_puts_standard_messages_on_bridge_keys() -> None:
    from mazebot.services.ros2.bridge import Bridge
    from mazebot.services.ros2.config import BridgeConfig

    router = MemoryRouter()
    bridge = Bridge(BridgeConfig(), MemoryBus(router, "ros2", namespace="bot"))
    bridge.start()
    probe = MemoryBus(router, "pytest", namespace="bot")
    seen: dict[str, list[bytes]] = {}
    probe.subscribe_raw("ros2/**", lambda k, d, _ts: seen.setdefault(k, []).append(d))
    probe.publisher(T.ODOM).put(Odometry(stamp_ns=2_500_000_000, x_m=1.5, y_m=0.5,
                                         yaw_rad=1.0, v_mps=0.2))
    probe.publisher(T.CMD_VEL).put(VelocityCommand(stamp_ns=2_500_000_000, linear_mps=0.1,
                                                   angular_radps=-0.4))
    probe.put_raw("bot/odom", b"{not json")  # dropped at the edge, the bridge goes on
    bridge.drain()
    assert sorted(seen) == ["ros2/bot/cmd_vel", "ros2/bot/odom", "ros2/tf"], sorted(seen)
    ts = jazzy()
    o = ts.deserialize_cdr(seen["ros2/bot/odom"][0], "nav_msgs/msg/Odometry")
    assert (o.pose.pose.position.x, o.pose.pose.position.y, o.header.stamp.sec) == (1.5, 0.5, 2)
    tw = ts.deserialize_cdr(seen["ros2/bot/cmd_vel"][0], "geometry_msgs/msg/Twist")
    assert (tw.linear.x, tw.angular.z) == (0.1, -0.4)
    tf = ts.deserialize_cdr(seen["ros2/tf"][0], "tf2_msgs/msg/TFMessage")
    assert {(t.header.frame_id, t.child_frame_id) for t in tf.transforms} == {
        ("odom", "base_footprint"), ("map", "odom"), ("base_footprint", "base_link"),
        ("base_link", "base_scan")}
    assert bridge.bus.rejected["odom"] == 1


@pytest.mark.system
def test_bridge_keys_through_a_real_router(router: str, tmp_path: Path) -> None:
    """The robot-mode bridge as a process (``mazebot ros2 --bridge-only``) on a real zenoh
    router: CDR on the zenoh-bridge-ros2dds keys in, mazebot JSON out, and back."""
    from mazebot.common.bus import Bus, BusConfig

    cfg = tmp_path / "bridge.toml"
    x, y, th = MAZE_IN_ODOM
    cfg.write_text(f'mode = "robot"\nkey_prefix = "ros2"\n[robot]\nwidth = 5\nheight = 2\n'
                   f'maze_x_m = {x}\nmaze_y_m = {y}\nmaze_yaw_rad = {th}\n')
    proc = start_process("ros2", mazebot_cmd("ros2", "--config", str(cfg), "--bridge-only",
                                             "--connect", router, "--namespace", "test"),
                         log_dir=tmp_path)
    ts = jazzy()
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    with Bus(BusConfig(connect=[router], namespace="test"), "pytest") as bus:
        assert not bus.wait_alive(["ros2"], timeout_s=20), proc.log_text()[-2000:]
        bus.subscribe_raw("test/**", lambda k, d, _ts: got.put((k, d)))
        bus.subscribe_raw("ros2/cmd_vel", lambda k, d, _ts: got.put((k, d)))
        scan_pub = bus.session.declare_publisher("ros2/scan")
        odom_pub = bus.session.declare_publisher("ros2/odom")
        cmd_pub = bus.publisher(T.CMD_VEL)

        # Kept by key: samples of different keys come in any order (odometry has a higher
        # Zenoh priority than the scan published just before it, so it may overtake it).
        by_key: dict[str, list[bytes]] = {}

        def wait_for(key: str) -> bytes:
            for _ in range(200):
                if by_key.get(key):
                    return by_key[key].pop(0)
                try:
                    k, d = got.get(timeout=0.1)
                except queue.Empty:
                    continue
                by_key.setdefault(k, []).append(d)
            raise AssertionError(f"nothing on {key} within 20 s (got {sorted(by_key)}):\n"
                                 f"{proc.log_text()[-2000:]}")

        # Its token is declared after its subscriptions, on the same link: they are routed.
        scan = LaserScan(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=math.tau / 360,
                         range_min_m=0.12, range_max_m=3.5, ranges_m=[4.5] + [1.0] * 359)
        odom = Odometry(stamp_ns=100_000_000, x_m=0.5, y_m=0.5, yaw_rad=0.0, v_mps=0.1)
        scan_pub.put(robot_scan(ts, scan))
        odom_pub.put(robot_odom(ts, odom))
        s = decode(wait_for("test/scan"), LaserScan)
        o = decode(wait_for("test/odom"), Odometry)
        assert s.stamp_ns == o.stamp_ns == odom.stamp_ns + OFFSET_NS
        assert s.ranges_m[0] == 4.5 and s.ranges_m[1] == pytest.approx(1.0)
        assert (o.x_m, o.y_m, o.yaw_rad) == pytest.approx((0.5, 0.5, 0.0), abs=1e-9)
        assert o.with_scan, "the odometry does not announce the scan sent with it"
        cmd_pub.put(VelocityCommand(stamp_ns=o.stamp_ns, linear_mps=0.2, angular_radps=0.5))
        tw = ts.deserialize_cdr(wait_for("ros2/cmd_vel"), "geometry_msgs/msg/Twist")
        assert (tw.linear.x, tw.angular.z) == (0.2, 0.5)
        scan_pub.undeclare()
        odom_pub.undeclare()
    code = proc.stop()
    assert code == 0, proc.log_text()[-2000:]
