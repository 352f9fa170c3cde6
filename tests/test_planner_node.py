"""The planner process through a real router: the test plays the simulator (odom) and range
detection (obstacles, the latched map) and checks every Plan against the pure tracker."""

from __future__ import annotations

import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus
from mazebot.common.maze import DIRECTION_ORDER, Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import Event, Odometry, Plan
from mazebot.services.planner.registry import make_planner
from mazebot.services.planner.tracker import Tracker
from tests.helpers import get_from, wait_until

TICK_NS = 100_000_000


def sense(true: Maze, known: Maze, cell: tuple[int, int]) -> None:
    for d in DIRECTION_ORDER:
        known.set_wall(cell, d, true.wall(cell, d))


def next_plan(bus: Bus, stamp_ns: int, events: list[Event]) -> Plan:
    for _ in range(50):
        topic, msg = get_from(bus.inbox, timeout_s=10, what=f"a plan stamped {stamp_ns}")
        if topic is T.EVENTS:
            events.append(msg)
            continue
        assert topic is T.PLANNER
        assert msg.stamp_ns == stamp_ns, f"plan stamped {msg.stamp_ns}, want {stamp_ns}"
        return msg
    raise AssertionError("no plan among 50 messages")


@pytest.mark.system
@pytest.mark.timeout(90)
def test_planner_node_answers_each_tick_like_the_tracker(bus: Bus, service) -> None:
    true = load_maze()
    known = true.unknown_copy()
    sense(true, known, (0, 0))
    latched = known.to_wallmap(stamp_ns=0, version=1, sensing="cell")
    bus.serve(T.MAP, lambda: latched)
    bus.subscribe_many((T.PLANNER, T.EVENTS))
    odom_pub, obst_pub = bus.publisher(T.ODOM), bus.publisher(T.OBSTACLES)
    proc = service("planner", "--planner", "astar")
    proc.wait_for_line("planner ready", timeout_s=30)
    assert not bus.wait_alive(["planner"], timeout_s=10), "planner liveliness token"
    wait_until(lambda: odom_pub.matching() and obst_pub.matching(), timeout_s=10,
               what="the planner's odom and obstacles subscriptions to match")

    oracle = Tracker(true, make_planner("astar"))
    events: list[Event] = []
    version = 1
    # (x, y) per tick: centre of (0,0), past it, entering (1,0), its centre, then the goal.
    poses = [(0.5, 0.5), (0.8, 0.5), (1.1, 0.5), (1.5, 0.5), (1.5, 0.8), (4.5, 4.5)]
    for k, (x, y) in enumerate(poses):
        stamp = k * TICK_NS
        c = true.cell_at(x, y)
        cx, cy = true.cell_center(c)
        if abs(x - cx) + abs(y - cy) < 0.15 and any(
                known.wall(c, d) != true.wall(c, d) for d in DIRECTION_ORDER):
            sense(true, known, c)
            version += 1
        odom = Odometry(stamp_ns=stamp, x_m=x, y_m=y, yaw_rad=0.0)
        obstacles = known.to_wallmap(stamp_ns=stamp, version=version, sensing="cell")
        if k == 2:
            obst_pub.put_raw(b'{"stamp_ns": 2, "width": "six"}')  # must not kill it
        if k == 3:  # inputs may come in either order
            obst_pub.put(obstacles)
            odom_pub.put(odom)
        else:
            odom_pub.put(odom)
            obst_pub.put(obstacles)
        plan = next_plan(bus, stamp, events)
        oracle.update_map(obstacles)
        assert plan == oracle.step(odom).plan, f"tick {k}"
        assert plan.path[0] == plan.cell == c and plan.path[-1] == (4, 4)
        if k == 1:  # the simulator re-sends tick 1: the same answer again, no new search
            odom_pub.put(odom)
            assert next_plan(bus, stamp, events) == plan
    assert [p for p in (plan.status, plan.arrived)] == ["reached", (4, 4)]
    wait_until(lambda: bool(events) or _drain(bus, events), timeout_s=10,
               what="the goal_reached event")
    assert [e.kind for e in events] == ["goal_reached"] and events[0].source == "planner"
    code = proc.stop()
    log = proc.log_text()
    assert code == 0, log[-2000:]
    assert "picked up the latched wall map (version 1)" in log
    assert "dropped malformed WallMap on test/obstacles" in log


def _drain(bus: Bus, events: list[Event]) -> bool:
    while not bus.inbox.empty():
        topic, msg = bus.inbox.get_nowait()
        if topic is T.EVENTS:
            events.append(msg)
    return bool(events)


@pytest.mark.system
@pytest.mark.timeout(60)
def test_realtime_node_answers_each_odom_with_the_latest_map(bus: Bus, service) -> None:
    m = Maze.empty(3, 3, fill=0, boundary=1, goals=[(2, 2)])
    bus.subscribe_many((T.PLANNER, T.EVENTS))
    odom_pub, obst_pub = bus.publisher(T.ODOM), bus.publisher(T.OBSTACLES)
    proc = service("planner", "--realtime", "--planner", "dstar", "--diagonal",
                   "--maze", "-")  # "-" is not a file: a clear error, exit 2
    wait_until(lambda: proc.popen.poll() is not None, timeout_s=20,
               what="the planner to exit on a missing maze file")
    assert proc.popen.returncode == 2 and "cannot read maze file" in proc.log_text()

    from mazebot.common.mazeio import save_maze
    maze_file = proc.log_path.parent / "open3.txt"
    save_maze(m, maze_file)
    proc = service("planner", "--realtime", "--planner", "dstar", "--diagonal",
                   "--maze", str(maze_file))
    proc.wait_for_line("planner ready", timeout_s=30)
    assert not bus.wait_alive(["planner"], timeout_s=10), "planner liveliness token"
    wait_until(lambda: odom_pub.matching() and obst_pub.matching(), timeout_s=10,
               what="the planner's odom and obstacles subscriptions to match")
    obst_pub.put(m.to_wallmap(stamp_ns=0, version=3))
    events: list[Event] = []
    seen_map = 0
    for k in range(40):  # stamps need not match in realtime: each odom gets one answer
        odom_pub.put(Odometry(stamp_ns=(k + 5) * TICK_NS, x_m=0.5, y_m=0.5, yaw_rad=0.0))
        plan = next_plan(bus, (k + 5) * TICK_NS, events)
        assert plan.diagonal and plan.planner == "dstar" and plan.cell == (0, 0)
        if plan.map_version == 0:  # the map has not arrived yet: free space, straight moves
            assert seen_map == 0 and plan.path[-1] == (2, 2)
            continue
        assert plan.map_version == 3
        assert plan.path == [(0, 0), (1, 1), (2, 2)]
        assert (plan.next_x_m, plan.next_y_m) == (1.5, 1.5)
        seen_map += 1
        if seen_map == 3:
            break
    assert seen_map == 3, "the obstacles map never reached the planner"
    assert proc.stop() == 0, proc.log_text()[-2000:]


def test_config_file_errors_name_the_field(tmp_path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    from mazebot.services.planner.node import cli

    bad = tmp_path / "planner.toml"
    bad.write_text('planner = "astar"\narrive_tol = 0.1\n')
    assert cli(["--config", str(bad)]) == 2
    assert "planner.toml" in (err := capsys.readouterr().err) and "arrive_tol" in err
    bad.write_text('planner = "bfs"\n')
    assert cli(["--config", str(bad)]) == 2
    assert "unknown planner 'bfs'" in capsys.readouterr().err
