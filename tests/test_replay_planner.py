"""``mazebot replay FILE --into planner --compare``: a run of the real planner, recorded by
the real recorder, is fed back to a fresh planner and every plan is reproduced; another
planner algorithm reports the differences and exits 1."""

from __future__ import annotations

import math
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import pytest

from common import topics as T
from common.bus import Bus
from common.maze import Maze
from common.mazeio import seed_maze_path
from common.messages import Odometry, Plan, encode
from services.recorder.reader import read_bag
from services.recorder.replay_planner import Comparison, plan_differences, planner_ticks
from services.recorder.writer import BagWriter
from tests.helpers import get_from, mazebot_cmd, python_env, wait_until
from tests.recorder_samples import TICK_NS, lockstep_run, seed_maze

NS = "test"


def _plan(**kw: Any) -> Plan:
    base = dict(stamp_ns=0, status="exploring", path=[(0, 0), (0, 1)], next_x_m=0.5,
                next_y_m=1.5, planner="astar")
    base.update(kw)
    return Plan(**base)  # type: ignore[arg-type]


def test_plan_differences_and_report() -> None:
    a = _plan()
    assert plan_differences(a, a) == []
    b = msgspec.structs.replace(a, path=[(0, 0), (1, 0)], replans=3)
    assert plan_differences(a, b) == [("path", [(0, 0), (0, 1)], [(0, 0), (1, 0)]),
                                      ("replans", 0, 3)]
    assert plan_differences(a, b, ignore=["replans"]) == [("path", [(0, 0), (0, 1)],
                                                           [(0, 0), (1, 0)])]
    c = Comparison()
    c.add(0, a, a)
    c.add(TICK_NS, a, b)
    text = c.report()
    assert text.startswith("1/2 plans identical")
    assert "tick 0.100 s: path: recorded [(0, 0), (0, 1)] != replayed [(0, 0), (1, 0)]" in text


def test_planner_ticks_take_the_first_copy_and_skip_incomplete(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "r.mcap", namespace="bot", foxglove=False)
    run = list(lockstep_run(5))
    for t, m in run:
        w.record(t.key("bot"), encode(m))
    resent = [(t, m) for t, m in run if m.stamp_ns == 4 * TICK_NS and t in (T.ODOM, T.PLANNER)]
    for t, m in resent:  # a re-sent tick: the copies are the same bytes, the first is used
        w.record(t.key("bot"), encode(m))
    w.record("bot/planner", encode(_plan(stamp_ns=9 * TICK_NS)))  # no inputs recorded
    w.finish()
    bag = read_bag(tmp_path / "r.mcap")
    pt = planner_ticks(bag)
    assert [t.stamp_ns for t in pt.ticks] == [k * TICK_NS for k in range(5)]
    assert pt.skipped == [9 * TICK_NS]
    assert all([n for n, _ in t.inputs] == ["odom", "obstacles"] for t in pt.ticks)
    # Realtime: the planner answers each odom with the latest map, the one recorded before.
    rt = planner_ticks(bag, realtime=True)
    assert [t.stamp_ns for t in rt.ticks] == [k * TICK_NS for k in range(5)]
    assert [n for n, _ in rt.ticks[0].inputs] == ["odom"]
    assert [n for n, _ in rt.ticks[1].inputs] == ["obstacles", "odom"]


def _drive(bus: Bus, maze: Maze, ticks: int) -> list[Plan]:
    """Play sim + range detection against the real planner: the robot steps 0.25 m towards
    each waypoint; a cell's four walls become known once the robot is at its centre."""
    odom_pub, obst_pub = bus.publisher(T.ODOM), bus.publisher(T.OBSTACLES)
    wait_until(lambda: odom_pub.matching() and obst_pub.matching(), timeout_s=10,
               what="the planner's subscribers")
    known = maze.unknown_copy()
    x, y = maze.cell_center(maze.start)
    version = 0
    plans = []
    for k in range(ticks):
        s = k * TICK_NS
        cell = maze.cell_at(x, y)
        cx, cy = maze.cell_center(cell)
        if math.hypot(x - cx, y - cy) < 0.15:
            changed = [known.set_wall(cell, d, maze.wall(cell, d)) for d in "ENWS"]
            version += any(changed)
        odom_pub.put(Odometry(stamp_ns=s, x_m=x, y_m=y, yaw_rad=0.0))
        obst_pub.put(known.to_wallmap(stamp_ns=s, version=version, sensing="cell"))
        while True:
            _, plan = get_from(bus.inbox, timeout_s=10, what=f"plan stamped {s}")
            if plan.stamp_ns == s:
                break
        plans.append(plan)
        if plan.status == "reached":
            break
        dx, dy = plan.next_x_m - x, plan.next_y_m - y
        d = math.hypot(dx, dy)
        if d > 1e-9:
            step = min(d, 0.25)
            x, y = x + dx / d * step, y + dy / d * step
    return plans


@pytest.mark.system
@pytest.mark.timeout(150)
def test_replay_into_planner_reproduces_every_plan(bus: Bus, service: Any, router: str,
                                                   tmp_path: Path) -> None:
    maze = seed_maze()
    bus.serve(T.MAZE, lambda: maze.to_info())
    bus.subscribe(T.PLANNER)
    out = tmp_path / "run.mcap"
    planner = service("planner", "--planner", "astar", "--maze", str(seed_maze_path()))
    rec = service("recorder", "--out", str(out), "--meta", f"maze={seed_maze_path()}",
                  "--meta", "planner=astar")
    planner.wait_for_line("planner ready", timeout_s=30)
    rec.wait_for_line("recorder ready", timeout_s=30)
    assert not bus.wait_alive(["planner", "recorder"], timeout_s=10), "liveliness tokens"
    plans = _drive(bus, maze, 400)
    assert plans[-1].status == "reached", f"run did not reach the goal in {len(plans)} ticks"
    assert len({tuple(p.arrived) for p in plans}) > 5 and plans[-1].replans > 1

    def recorded_all() -> bool:
        return Counter(m.topic for m in read_bag(out).messages)[T.PLANNER.key(NS)] >= len(plans)

    wait_until(recorded_all, timeout_s=20, what="every plan flushed to the recording")
    assert rec.stop() == 0, rec.log_text()

    def replay(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            mazebot_cmd("replay", str(out), "--into", "planner", "--connect", router,
                        "--namespace", "again", "--no-progress", *extra),
            capture_output=True, text=True, timeout=120, env=python_env())

    same = replay("--compare")
    assert same.returncode == 0, same.stdout + same.stderr
    assert f"{len(plans)}/{len(plans)} plans identical" in same.stdout, same.stdout

    other = replay("--compare", "--planner", "floodfill")
    assert other.returncode == 1, other.stdout + other.stderr
    assert "plans differ" in other.stdout and "planner: recorded 'astar' != replayed " \
        "'floodfill'" in other.stdout, other.stdout
