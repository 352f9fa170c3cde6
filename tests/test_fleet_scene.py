"""A fleet's Foxglove scene in its one MCAP (services.recorder.fleetscene, fleetrec with
``foxglove=True``), on the in-memory bus without physics: two robots publish typed messages,
the fleet recorder writes them and the scene, and the file reads back (mcap's reader, every
Foxglove message checked against the official schemas) with each robot's channels under its
namespace, its frames under it and connected to the shared ``map``, its own colour, its held
cells as the plan's, and the maze drawn once from what the robots know together."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from google.protobuf.json_format import MessageToDict
from google.protobuf.message import Message
from mcap.reader import make_reader

from mazebot.common import frames as F
from mazebot.common import topics as T
from mazebot.common.bus import StopFlag
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus, MemoryRouter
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
)
from mazebot.services.recorder.fleetrec import fleet_recorder
from mazebot.services.recorder.fleetscene import FLEET_NAMESPACE, FleetScene, merged_map
from mazebot.services.recorder.foxglove import PALETTE, FoxgloveScene
from tests.recorder_samples import TICK_NS, seed_maze
from tests.test_foxglove_schemas import check_message
from tests.test_tf_tree import FRAME_FIELDS, _pb_frames, reachable

ROBOTS = ("bot1", "bot2")
TICKS = 10
#: Each robot's [cell, next] per tick: bot1 moves north, bot2 holds then waits in its cell.
PATHS: dict[str, list[list[Cell]]] = {
    "bot1": [[(0, 0), (0, 1)]] * 5 + [[(0, 1), (0, 2)]] * 5,
    "bot2": [[(1, 0), (1, 1)]] * 4 + [[(1, 0)]] * 6,
}
#: The cell whose walls each robot has sensed from tick 3 on (its map's version 1).
SENSED: dict[str, Cell] = {"bot1": (0, 0), "bot2": (1, 0)}
SCENE = ("tf", "scan", "robot", "plan", "trail", "log", "status")


def robot_run(ns: str, k_robot: int, maze: Maze) -> Iterator[tuple[T.Topic, msgspec.Struct]]:
    """One robot's lockstep messages: scan, odom, obstacles, planner each tick, an event."""
    known = maze.unknown_copy()
    for k in range(TICKS):
        s = k * TICK_NS
        path = PATHS[ns][k]
        x, y = maze.cell_center(path[0])
        yield T.SCAN, LaserScan(stamp_ns=s, angle_min_rad=-math.pi,
                                angle_increment_rad=2 * math.pi / 36, range_min_m=0.12,
                                range_max_m=3.5, ranges_m=[1.0 + 0.01 * i for i in range(36)])
        yield T.ODOM, Odometry(stamp_ns=s, x_m=x, y_m=y + 0.01 * k, yaw_rad=math.pi / 2,
                               v_mps=0.1)
        if k == 3:
            for d in "ENWS":
                known.set_wall(SENSED[ns], d, maze.wall(SENSED[ns], d))
        yield T.OBSTACLES, known.to_wallmap(stamp_ns=s, version=int(k >= 3), sensing="lidar")
        nx, ny = maze.cell_center(path[-1])
        yield T.PLANNER, Plan(stamp_ns=s, status="exploring", path=path, next_x_m=nx,
                              next_y_m=ny, planner="dstar", cell=path[0], arrived=path[0])
        if k == 5:
            yield T.EVENTS, Event(stamp_ns=s, kind="info", source="planner",
                                  message=f"{ns} robot {k_robot}")


def read(path: Path) -> dict[str, list[tuple[int, Message]]]:
    """Every Foxglove protobuf message by channel, (log time, official message)."""
    out: dict[str, list[tuple[int, Message]]] = defaultdict(list)
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None, channel.topic
            if channel.message_encoding == "protobuf":
                out[channel.topic].append((message.log_time,
                                           check_message(schema.name, message.data)))
            else:
                out.setdefault(channel.topic, [])
    return dict(out)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[tuple[int, Message]]]:
    path = tmp_path_factory.mktemp("fleet") / "fleet.mcap"
    maze = seed_maze()
    router, stop = MemoryRouter(), StopFlag()
    target = fleet_recorder(router, ROBOTS, path, metadata={}, stop=stop, foxglove=True)
    asked = StopFlag()

    def supplier() -> MazeInfo:
        asked.set()
        return maze.to_info()

    MemoryBus(router, "sim", namespace="bot1").serve(T.MAZE, supplier)
    with ThreadPoolExecutor(1) as pool:
        done = pool.submit(target)
        for k, ns in enumerate(ROBOTS):
            bus = MemoryBus(router, "sim", namespace=ns)
            for topic, msg in robot_run(ns, k, maze):
                bus.publisher(topic).put(msg)
        assert asked.wait(5), "the recorder's request for the true maze"
        stop.set()
        assert done.result(timeout=10) == 0, "the recorder's exit code after the stop"
    return read(path)


def test_each_robot_has_its_scene_under_its_namespace_and_the_maze_is_drawn_once(
        recording: dict[str, list[tuple[int, Message]]]) -> None:
    scene = {k for k in recording if "/foxglove/" in k}
    assert scene == {f"{ns}/foxglove/{ch}" for ns in ROBOTS for ch in SCENE} | {
        f"{FLEET_NAMESPACE}/foxglove/walls"}
    for ns in ROBOTS:  # the bus channels are all still there
        assert {f"{ns}/{t}" for t in ("odom", "scan", "obstacles", "planner")} <= set(recording)
        assert len(recording[f"{ns}/foxglove/tf"]) == TICKS
        assert len(recording[f"{ns}/foxglove/scan"]) == TICKS


def test_each_robots_frames_are_under_its_namespace_and_hang_off_the_shared_map(
        recording: dict[str, list[tuple[int, Message]]]) -> None:
    for ns in ROBOTS:
        named: set[str] = set()
        edges: set[tuple[str, str]] = set()
        for ch in SCENE:
            for stamp, pb in recording[f"{ns}/foxglove/{ch}"]:
                if ch == "tf":
                    tree = [(t.parent_frame_id, t.child_frame_id)
                            for t in pb.transforms]  # type: ignore[attr-defined]
                    assert set(tree) == set(F.robot_tree(ns))  # the whole tree every time
                    assert {t.timestamp.ToNanoseconds()
                            for t in pb.transforms} == {stamp}  # type: ignore[attr-defined]
                    edges.update(tree)
                else:
                    named.update(v for f, v in _pb_frames(pb) if f in FRAME_FIELDS)
        assert edges == {(F.MAP, f"{ns}/odom"), (f"{ns}/odom", f"{ns}/base_footprint"),
                         (f"{ns}/base_footprint", f"{ns}/base_link"),
                         (f"{ns}/base_link", f"{ns}/base_scan")}
        assert all(f == F.MAP or f.startswith(ns + "/") for f in named | set(sum(edges, ())))
        # plan and trail in map, the robot in its base_link, its scan in its base_scan
        assert named == {F.MAP, f"{ns}/base_link", f"{ns}/base_scan"}
        assert named <= reachable(edges)
    walls = {v for _, pb in recording[f"{FLEET_NAMESPACE}/foxglove/walls"]
             for f, v in _pb_frames(pb) if f in FRAME_FIELDS}
    assert walls == {F.MAP}


def _colours(pb: Message, kind: str) -> set[tuple[float, ...]]:
    """The colours of one kind of primitive (cubes, lines, ...) of a scene update."""
    return {(p.color.r, p.color.g, p.color.b, p.color.a)
            for e in pb.entities for p in getattr(e, kind)}  # type: ignore[attr-defined]


def test_each_robot_is_drawn_in_its_own_colour(
        recording: dict[str, list[tuple[int, Message]]]) -> None:
    body, path = {}, {}
    for k, ns in enumerate(ROBOTS):
        (_, robot), = recording[f"{ns}/foxglove/robot"]
        own = pytest.approx(PALETTE[k])
        body[ns] = _colours(robot, "cylinders") - {(0.08, 0.08, 0.08, 1.0)}  # not the wheels
        assert [c == own for c in body[ns]] == [True], body[ns]
        for _, plan in recording[f"{ns}/foxglove/plan"]:
            path[ns] = _colours(plan, "lines") | _colours(plan, "spheres")
            assert [c == own for c in path[ns]] == [True], path[ns]
    assert body["bot1"] != body["bot2"] and path["bot1"] != path["bot2"]
    assert len(set(PALETTE)) == len(PALETTE) == 10


def test_the_held_squares_are_the_plans_cells(
        recording: dict[str, list[tuple[int, Message]]]) -> None:
    s = seed_maze().cell_size_m
    for k, ns in enumerate(ROBOTS):
        plans = recording[f"{ns}/foxglove/plan"]
        # one per change of the plan: bot1 moves once, bot2 stops reserving once
        assert [stamp // TICK_NS for stamp, _ in plans] == [0, 5 if ns == "bot1" else 4]
        for stamp, pb in plans:
            held, = (e for e in pb.entities if e.id == "held")  # type: ignore[attr-defined]
            cells = [(round(c.pose.position.x / s - 0.5), round(c.pose.position.y / s - 0.5))
                     for c in held.cubes]
            assert cells == [tuple(c) for c in PATHS[ns][stamp // TICK_NS]]
            r, g, b, _ = PALETTE[k]
            assert [(c.color.r, c.color.g, c.color.b, c.color.a) for c in held.cubes] == [
                pytest.approx((r, g, b, 0.35))] * len(cells)
            assert all(c.size.x < s and c.size.z < 0.05 for c in held.cubes)


def _category_counts(pb: Message) -> dict[str, int]:
    return {e.id.removeprefix("walls/"): len(e.cubes)  # type: ignore[attr-defined]
            for e in pb.entities if e.id.startswith("walls/")}  # type: ignore[attr-defined]


def test_the_maze_is_the_true_walls_coloured_by_what_the_robots_know_together(
        recording: dict[str, list[tuple[int, Message]]]) -> None:
    maze = seed_maze()
    known = maze.unknown_copy()
    for cell in SENSED.values():
        for d in "ENWS":
            known.set_wall(cell, d, maze.wall(cell, d))
    walls_known = int(np.count_nonzero((known.h == WALL) & (maze.h == WALL))
                      + np.count_nonzero((known.v == WALL) & (maze.v == WALL)))
    walls_true = int(np.count_nonzero(maze.h == WALL) + np.count_nonzero(maze.v == WALL))
    one_cell = sum(v == WALL for v in maze.cell_walls(SENSED["bot1"]).values())
    assert walls_known > one_cell > 0  # the check needs both robots' walls
    walls = recording[f"{FLEET_NAMESPACE}/foxglove/walls"]
    # drawn when the maze came, with the first map and when a robot's sensing changed the
    # merged map (bot1 at tick 3, bot2 at tick 3 of its run, after all of bot1's): not per
    # message, nor for bot2's first map, which adds nothing
    stamps = [stamp for stamp, _ in walls]
    assert len(stamps) == 4 and {0, 3 * TICK_NS, 9 * TICK_NS} <= set(stamps), stamps
    assert _category_counts(walls[-1][1]) == {"known": walls_known,
                                              "unknown": walls_true - walls_known,
                                              "missed": 0, "phantom": 0}


def test_the_merged_map_takes_a_wall_over_open_and_open_over_unknown() -> None:
    a, b = Maze.empty(2, 1), Maze.empty(2, 1)
    a.v[0] = [WALL, OPEN, UNKNOWN]
    b.v[0] = [OPEN, UNKNOWN, UNKNOWN]
    b.h[0] = [OPEN, WALL]
    m = merged_map([a, b, Maze.empty(3, 3, fill=WALL)])  # another size: left out
    assert m is not None and (m.width, m.height) == (2, 1)
    assert m.v.tolist() == [[WALL, OPEN, UNKNOWN]]
    assert m.h.tolist() == [[OPEN, WALL], [UNKNOWN, UNKNOWN]]
    assert a.v.tolist() == [[WALL, OPEN, UNKNOWN]], "the robot's map is left as it was"
    assert merged_map([]) is None


def _plain(pb: Message, prefix: str) -> Any:
    """A message as a dict, its frames' ``prefix/`` removed and its colours dropped."""
    def strip(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: (v.removeprefix(prefix + "/") if k in ("frameId", "parentFrameId",
                                                              "childFrameId") else strip(v))
                    for k, v in value.items() if k != "color"}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value
    return strip(MessageToDict(pb))


def test_a_fleets_robot_is_the_single_robots_scene_with_its_frames_and_colour() -> None:
    """The same messages through the single robot's scene and a fleet member's: equal but
    for the member's frame prefix, its colours and its held cells; the single robot's
    frames are unprefixed (its bytes are the tests of test_foxglove_channels, test_tf_tree)."""
    maze = seed_maze()
    single, fleet = FoxgloveScene(), FleetScene(ROBOTS)
    member = fleet.robots["bot2"]
    single.set_maze(maze.to_info())
    fleet.set_maze(maze.to_info())
    got: dict[str, list[tuple[Any, Any]]] = defaultdict(list)
    for topic, msg in robot_run("bot2", 1, maze):
        a, b = single.on_message(topic, msg), member.on_message(topic, msg)
        assert [d.channel for d in a if d.channel != "foxglove/walls"] == \
            [d.channel for d in b]  # the member leaves the walls to the fleet
        for da, db in zip((d for d in a if d.channel != "foxglove/walls"), b, strict=True):
            if da.channel == "foxglove/status":
                assert da.data == db.data
                continue
            name = {"tf": "foxglove.FrameTransforms", "scan": "foxglove.LaserScan",
                    "trail": "foxglove.PosesInFrame", "log": "foxglove.Log"}.get(
                        da.channel.removeprefix("foxglove/"), "foxglove.SceneUpdate")
            pa, pb = check_message(name, da.data), check_message(name, db.data)
            assert "bot2/" not in str(MessageToDict(pa))
            got[da.channel].append((_plain(pa, "bot2"), _plain(pb, "bot2")))
    assert set(got) == {f"foxglove/{c}" for c in SCENE} - {"foxglove/status"}
    for channel, pairs in got.items():
        for a, b in pairs:
            if channel == "foxglove/plan":
                held = [e for e in b["entities"] if e["id"] == "held"]
                assert len(held) == 1
                b = {**b, "entities": [e for e in b["entities"] if e["id"] != "held"]}
            assert a == b, channel
