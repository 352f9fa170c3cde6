"""``mazebot replay FILE --into planner``: a run of the real planner, recorded by the real
recorder, is fed back to a fresh planner and every plan is reproduced (comparing is the
default); another planner algorithm reports the real differences (the planner field left
out) and exits 1; with no ``--connect`` the replay brings its own router; a truncated
recording exits 3; a dead endpoint, an unknown planner or a planner that exits at once fail
in bounded time."""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig
from mazebot.common.maze import Maze
from mazebot.common.mazeio import seed_maze_path
from mazebot.common.messages import Odometry, Plan, encode
from mazebot.common.recording import read_bag
from mazebot.services.recorder.baginfo import EXIT_TRUNCATED
from mazebot.services.recorder.replay_planner import Comparison, plan_differences, planner_ticks
from mazebot.services.recorder.writer import BagWriter
from tests.helpers import (
    Proc,
    free_port,
    get_from,
    mazebot_cmd,
    python_env,
    start_process,
    wait_until,
)
from tests.recorder_samples import TICK_NS, lockstep_run, seed_maze, write_chunked_and_cut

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


def test_planner_ticks_leave_out_payloads_that_do_not_decode(tmp_path: Path) -> None:
    """A malformed copy recorded ahead of tick 2's odom and plan (the recorder stamps it with
    the last stamp seen, tick 2's) is neither fed nor compared: the good ones are."""
    w = BagWriter(tmp_path / "r.mcap", namespace="bot", foxglove=False)
    run = list(lockstep_run(4))
    for t, m in run:
        if m.stamp_ns == 2 * TICK_NS and t in (T.ODOM, T.PLANNER):
            w.record(t.key("bot"), b'{"stamp_ns": 200000000, "status": 7}')
        w.record(t.key("bot"), encode(m))
    w.finish()
    pt = planner_ticks(read_bag(tmp_path / "r.mcap"))
    assert [t.stamp_ns for t in pt.ticks] == [k * TICK_NS for k in range(4)]
    assert pt.malformed == 2 and pt.skipped == []
    good = {(t.name, m.stamp_ns): m for t, m in run}
    tick2 = pt.ticks[2]
    assert tick2.plan == good[("planner", 2 * TICK_NS)]
    assert tick2.inputs == [("odom", encode(good[("odom", 2 * TICK_NS)])),
                            ("obstacles", encode(good[("obstacles", 2 * TICK_NS)]))]


def test_replay_and_replay_planner_import_without_a_cycle() -> None:
    """The planner replay needs nothing of the bus replay (its CLI dispatches to it)."""
    code = ("import sys; import mazebot.services.recorder.replay_planner; "
            "assert 'mazebot.services.recorder.replay' not in sys.modules, 'cycle'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=python_env())
    assert done.returncode == 0, done.stderr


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


@dataclass(frozen=True)
class RecordedRun:
    path: Path
    plans: int


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    """A run of the real astar planner driven to the goal, recorded by the real recorder
    through a real router (stopped before the replays, which bring their own)."""
    tmp = tmp_path_factory.mktemp("recorded-run")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_process("router", mazebot_cmd("router", "--listen", endpoint), log_dir=tmp)
    procs: list[Proc] = []

    def service(name: str, *args: str) -> Proc:
        procs.append(start_process(name, mazebot_cmd(name, "--connect", endpoint,
                                                     "--namespace", NS, *args), log_dir=tmp))
        return procs[-1]

    out = tmp / "run.mcap"
    try:
        router.wait_for_line("router ready", timeout_s=20)
        maze = seed_maze()
        with Bus(BusConfig(connect=[endpoint], namespace=NS), "pytest") as bus:
            bus.serve(T.MAZE, lambda: maze.to_info())
            bus.subscribe(T.PLANNER)
            planner = service("planner", "--planner", "astar", "--maze", str(seed_maze_path()))
            rec = service("recorder", "--out", str(out), "--meta", f"maze={seed_maze_path()}",
                          "--meta", "planner=astar")
            planner.wait_for_line("planner ready", timeout_s=30)
            rec.wait_for_line("recorder ready", timeout_s=30)
            assert not bus.wait_alive(["planner", "recorder"], timeout_s=10), "liveliness"
            plans = _drive(bus, maze, 400)
            assert plans[-1].status == "reached", f"no goal in {len(plans)} ticks"
            assert len({tuple(p.arrived) for p in plans}) > 5 and plans[-1].replans > 1

            def recorded_all() -> bool:
                counts = Counter(m.topic for m in read_bag(out).messages)
                return counts[T.PLANNER.key(NS)] >= len(plans)

            wait_until(recorded_all, timeout_s=20, what="every plan flushed to the recording")
            assert rec.stop() == 0, rec.log_text()
    finally:
        for p in reversed(procs):
            p.stop()
        code = router.stop()
    assert code == 0, router.log_text()
    return RecordedRun(out, len(plans))


def replay(path: Path, *extra: str, timeout_s: float = 120
           ) -> tuple[subprocess.CompletedProcess[str], float]:
    """``mazebot replay PATH --into planner --no-progress EXTRA...``: (result, seconds)."""
    t0 = time.monotonic()
    done = subprocess.run(mazebot_cmd("replay", str(path), "--into", "planner",
                                      "--no-progress", *extra),
                          capture_output=True, text=True, timeout=timeout_s, env=python_env())
    return done, time.monotonic() - t0


def _differing_fields(stdout: str) -> set[str]:
    m = re.search(r"plans differ, in: ([a-z_, ]+);", stdout)
    assert m is not None, stdout
    return set(m[1].split(", "))


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(150)
def test_replay_into_the_recorded_planner_reproduces_every_plan(
        recorded_run: RecordedRun, router: str) -> None:
    """No --compare flag: comparing is the default."""
    n = recorded_run.plans
    same, _ = replay(recorded_run.path, "--connect", router, "--namespace", "again")
    assert same.returncode == 0, same.stdout + same.stderr
    assert f"{n}/{n} plans identical" in same.stdout, same.stdout
    assert "ignoring" not in same.stdout


@pytest.mark.system
@pytest.mark.timeout(150)
def test_replay_into_another_planner_lists_the_real_differences(
        recorded_run: RecordedRun, router: str) -> None:
    """floodfill explores the seed maze otherwise than astar: the paths differ. The planner
    field, different in every plan, is left out and the output says so."""
    other, _ = replay(recorded_run.path, "--connect", router, "--namespace", "again",
                      "--compare", "--planner", "floodfill")
    assert other.returncode == 1, other.stdout + other.stderr
    fields = _differing_fields(other.stdout)
    assert "path" in fields and "planner" not in fields, other.stdout
    assert "ignoring planner" in other.stdout, other.stdout
    assert "recorded with astar: the plans' planner field is left out" in other.stdout
    assert re.search(r"tick [0-9.]+ s: path: recorded ", other.stdout), other.stdout
    assert "planner: recorded" not in other.stdout, other.stdout


@pytest.mark.system
@pytest.mark.timeout(150)
def test_replay_into_planner_with_nothing_running_brings_its_own_router(
        recorded_run: RecordedRun) -> None:
    """The README's command, no --connect and no router: a private router on a free
    loopback port, stopped (exit 0) at the end."""
    n = recorded_run.plans
    done, _ = replay(recorded_run.path, "--compare", timeout_s=90)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{n}/{n} plans identical" in done.stdout, done.stdout
    m = re.search(r"private router on tcp/127\.0\.0\.1:(\d+)", done.stdout)
    assert m is not None, done.stdout
    assert f"private router tcp/127.0.0.1:{m[1]} stopped (exit 0)" in done.stderr, done.stderr
    with pytest.raises(ConnectionRefusedError), \
            socket.create_connection(("127.0.0.1", int(m[1])), timeout=5):
        pass  # the router is gone: nothing listens on its port any more


def rechunked_and_cut(src: Path, tmp: Path, *, every: int = 50, keep: float = 0.5) -> Path:
    """The recording (bus channels, metadata) rewritten with a chunk closed every ``every``
    messages, as the recorder does every ``flush_interval_s`` in a longer run (this drive
    fits in one), then cut at ``keep`` of its bytes without summary nor footer (a recorder
    killed mid-run)."""
    bag = read_bag(src)
    full = tmp / "chunked.mcap"
    w = BagWriter(full, namespace=bag.namespace, metadata=bag.metadata["mazebot"],
                  foxglove=False, flush_interval_s=0.0)
    records = ((m.topic, m.data) for m in bag.messages if "/foxglove/" not in m.topic)
    return write_chunked_and_cut(w, records, full, tmp / "part.mcap", every=every, keep=keep)


@pytest.mark.system
@pytest.mark.timeout(150)
def test_replay_of_a_truncated_recording_compares_what_it_recovered_and_exits_3(
        recorded_run: RecordedRun, router: str, tmp_path: Path) -> None:
    part = rechunked_and_cut(recorded_run.path, tmp_path)
    bag = read_bag(part)
    assert not bag.complete
    kept = len(planner_ticks(bag).ticks)
    assert 0 < kept < recorded_run.plans
    done, _ = replay(part, "--connect", router, "--namespace", "cut")
    assert done.returncode == EXIT_TRUNCATED, done.stdout + done.stderr
    assert f"{kept}/{kept} plans identical" in done.stdout, done.stdout
    assert "is truncated" in done.stderr and f"exit {EXIT_TRUNCATED}" in done.stderr


def tiny_bag(path: Path) -> Path:
    w = BagWriter(path, namespace="bot", metadata={"planner": "astar"})
    w.record_maze(seed_maze().to_info())
    for t, m in lockstep_run(3):
        w.record(t.key("bot"), encode(m))
    w.finish()
    return path


def _fails_fast(done: subprocess.CompletedProcess[str], elapsed: float,
                needles: Sequence[str]) -> None:
    assert done.returncode == 2, done.stdout + done.stderr
    for needle in needles:
        assert needle in done.stderr, done.stderr
    assert elapsed < 20, f"took {elapsed:.1f} s"


@pytest.mark.slow
@pytest.mark.system
@pytest.mark.timeout(60)
def test_replay_into_planner_at_a_dead_endpoint_fails_naming_it(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    done, elapsed = replay(tiny_bag(tmp_path / "r.mcap"), "--connect", endpoint,
                           "--connect-timeout", "2", timeout_s=40)
    _fails_fast(done, elapsed, [f"no zenoh router answered at {endpoint} within 2 s"])


@pytest.mark.system
@pytest.mark.timeout(90)
def test_an_unknown_planner_is_refused_up_front(router: str, tmp_path: Path) -> None:
    done, elapsed = replay(tiny_bag(tmp_path / "r.mcap"), "--connect", router,
                           "--planner", "nosuch", timeout_s=45)
    _fails_fast(done, elapsed, ["--planner 'nosuch': unknown planner; "
                                "known: astar, dstar, floodfill, seed"])


@pytest.mark.system
@pytest.mark.timeout(90)
def test_a_planner_that_exits_at_once_fails_the_replay_at_once(router: str,
                                                                tmp_path: Path) -> None:
    """The child planner refuses a flag and exits 2 at once: no waiting for its token."""
    done, elapsed = replay(tiny_bag(tmp_path / "r.mcap"), "--connect", router,
                           "--planner-arg=--no-such-flag", timeout_s=45)
    _fails_fast(done, elapsed, ["the planner exited 2 before coming up",
                                "unrecognized arguments: --no-such-flag"])
