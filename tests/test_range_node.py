"""Range detection through the real processes: ``mazebot range_detect`` behind a real router,
fed synthetic scans and odometry tick by tick (lockstep), answered on ``obstacles``."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import UNKNOWN, LaserScan, Odometry, WallMap
from mazebot.services.range_detect.core import RangeDetector
from mazebot.services.range_detect.node import RangeService
from mazebot.services.range_detect.synth import ScanSynth, drive, path_poses
from tests.harness import Harness
from tests.helpers import get_from, wait_until

TICK_NS = 100_000_000


def next_map(bus: Bus, stamp_ns: int, *, timeout_s: float = 10.0) -> WallMap:
    """The obstacles message stamped ``stamp_ns`` (older ones are skipped)."""
    while True:
        topic, msg = get_from(bus.inbox, timeout_s=timeout_s,
                              what=f"obstacles stamped {stamp_ns}")
        if topic is T.OBSTACLES and msg.stamp_ns == stamp_ns:
            return msg
        assert topic is T.OBSTACLES and msg.stamp_ns < stamp_ns, (
            f"unexpected {topic.name} stamped {msg.stamp_ns} while waiting for {stamp_ns}")


@pytest.mark.system
@pytest.mark.timeout(90)
# lidar: the process imports numba and loads the compiled kernels (about 2 s more).
@pytest.mark.parametrize("mode", ["cell", pytest.param("lidar", marks=pytest.mark.slow)])
def test_range_detect_process_maps_the_seed_maze(service, bus: Bus, mode: str) -> None:
    maze = load_maze()
    proc = service("range_detect", "--sensing", mode)
    bus.subscribe(T.OBSTACLES)
    scan_pub = bus.publisher(T.SCAN)
    odom_pub = bus.publisher(T.ODOM)
    proc.wait_for_line("range_detect ready", timeout_s=30)
    assert bus.wait_alive(["range_detect"], timeout_s=10) == set(), "range_detect token"
    wait_until(lambda: scan_pub.matching() and odom_pub.matching(), timeout_s=10,
               what="range_detect subscribed to scan and odom")

    path = maze.shortest_path(unknown_open=False)
    assert path
    poses = path_poses(maze, path, step_m=0.1, turn_step_rad=0.8)
    synth = ScanSynth(maze, rng=np.random.default_rng(4))
    # The same input through the pure core, for comparison.
    reference = RangeDetector(maze.width, maze.height, maze.cell_size_m, mode)
    last: WallMap | None = None
    for k, (scan, odom) in enumerate(drive(synth, poses, tick_ns=TICK_NS)):
        reference.update(scan, odom)
        if k == 10:
            # Bad input mid-run: a short scan and a malformed payload; the tick is still
            # answered and the map is unchanged.
            scan_pub.put(msgspec.structs.replace(scan, ranges_m=scan.ranges_m[:90]))
            scan_pub.put_raw(b'{"stamp_ns": 1, "ranges_m": "garbage"}')
            odom_pub.put(odom)
            bad = next_map(bus, odom.stamp_ns)
            assert last is not None
            assert (bad.h_walls, bad.v_walls, bad.version) == (
                last.h_walls, last.v_walls, last.version)
            # The simulator re-sends the tick (a service restarted): same answer again.
            odom_pub.put(odom)
            assert next_map(bus, odom.stamp_ns) == bad
            # That tick's good scan arrives late: integrated, visible from the next tick.
            scan_pub.put(scan)
            continue
        scan_pub.put(scan)
        odom_pub.put(odom)
        last = next_map(bus, odom.stamp_ns)
        if k > 10:
            assert last.h_walls == reference.map.h.ravel().tolist(), f"tick {k}"
            assert last.v_walls == reference.map.v.ravel().tolist(), f"tick {k}"
    assert last is not None and last.sensing == mode
    h = np.asarray(last.h_walls).reshape(maze.h.shape)
    v = np.asarray(last.v_walls).reshape(maze.v.shape)
    assert np.all((h == UNKNOWN) | (h == maze.h)), "false or missed walls (h)"
    assert np.all((v == UNKNOWN) | (v == maze.v)), "false or missed walls (v)"
    assert np.count_nonzero(h != UNKNOWN) + np.count_nonzero(v != UNKNOWN) >= 4 * len(path) // 2

    latched = bus.fetch(T.MAP, timeout_s=5)
    assert latched == last, "the map queryable answers the last published map"

    code = proc.stop()
    log = proc.log_text()
    assert code == 0, f"range_detect exited {code}:\n{log[-2000:]}"
    assert "scan_length" in log and "dropped malformed LaserScan" in log, log[-3000:]


# ----- the lockstep side, without processes --------------------------------------------------
def _pairs(n: int) -> list[tuple[LaserScan, Odometry]]:
    maze = load_maze()
    poses = path_poses(maze, maze.shortest_path(unknown_open=False) or [], step_m=0.1)
    return list(drive(ScanSynth(maze, rng=np.random.default_rng(0)), poses[:n]))


def _harness(mode: str, *, lockstep: bool = True) -> Harness:
    maze = load_maze()
    return Harness(RangeService(RangeDetector(maze.width, maze.height, 1.0, mode)),
                   lockstep=lockstep)


def test_ticks_answer_each_odom_once_and_repeat_the_cached_answer() -> None:
    h = _harness("lidar")
    svc = h.node.service
    answers = {}
    for scan, odom in _pairs(12):
        [wm] = h.feed(scan, odom)
        assert isinstance(wm, WallMap) and wm.stamp_ns == odom.stamp_ns
        answers[odom.stamp_ns] = wm
    integrated = svc.detector.integrated
    scan, odom = _pairs(12)[-1]
    # A re-sent tick: the scan is not integrated twice, the cached answer is repeated.
    assert h.feed(scan, odom) == [answers[odom.stamp_ns]]
    assert svc.detector.integrated == integrated


def test_ticks_integrate_a_late_scan_and_count_rejections() -> None:
    h = _harness("cell")
    det = h.node.service.detector
    # Odometry that does not announce its scan (realtime, or a recording of an earlier
    # version): the tick is answered at once and a scan after it is late.
    (scan0, odom0), (scan1, odom1) = ((s, msgspec.structs.replace(o, with_scan=False))
                                      for s, o in _pairs(2))
    [first] = h.feed(odom0)
    assert first.version == 0
    h.feed(scan0)  # after its odom: integrated with the next tick, with its own pose
    # Outside the maze but within the runtime's margin: the detector rejects the pose.
    outside = msgspec.structs.replace(odom1, x_m=-0.3)
    [again] = h.feed(scan1, outside)
    assert det.version == 1, "the late scan of tick 0 was integrated"
    assert h.node.service.rejected == {"pose_outside": 1}
    assert again.version == 1 and again.stamp_ns == odom1.stamp_ns
    assert h.node.counters.late == 1


def test_realtime_answers_every_odom() -> None:
    h = _harness("cell", lockstep=False)
    _, odom = _pairs(1)[0]
    assert len(h.feed(odom)) == 1 and len(h.feed(odom)) == 1


def test_a_pose_far_outside_the_maze_never_reaches_the_detector() -> None:
    h = _harness("cell")
    (scan0, odom0), _ = _pairs(2)
    far = msgspec.structs.replace(odom0, x_m=-5.0)
    assert h.feed(scan0, far) == [], "a pose 5 m outside the maze is not a tick"
    assert h.node.counters.rejected == {("odom", "out_of_range"): 1}
    assert h.node.service.detector.integrated == 0
    [wm] = h.feed(odom0)
    assert wm.stamp_ns == odom0.stamp_ns, "the true tick is answered afterwards"

