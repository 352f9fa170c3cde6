"""System tests of the simulator process (``mazebot sim``) through the real test router.

The test acts as the controller: it subscribes to ``odom`` (and ``scan``, ``events``),
answers each tick with a ``cmd_vel`` stamped like the tick's odometry, and checks what the
simulator published. Nothing sleeps: every wait is on a message with a timeout.
"""

from __future__ import annotations

import math
import signal
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus
from mazebot.common.config import deploy_path, load_config
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import Event, LaserScan, Odometry, VelocityCommand
from mazebot.common.walls import cast_rays, wall_boxes
from mazebot.sim.config import SimConfig
from tests.helpers import get_from

pytestmark = pytest.mark.system

TICK_NS = 100_000_000
START_S = 30.0  # a cold start imports pybullet and joins the router
Command = tuple[float, float]


class Driver:
    """Plays the controller for a simulator on the test bus."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.odoms: dict[int, Odometry] = {}
        self.odom_copies: dict[int, list[Odometry]] = {}
        self.scans: dict[int, list[LaserScan]] = {}
        self.events: list[Event] = []
        bus.subscribe_many((T.ODOM, T.SCAN, T.EVENTS))  # in the simulator's order
        self.cmd = bus.publisher(T.CMD_VEL)
        bus.declare_alive()  # the simulator is started with --await pytest

    def next(self, *, timeout_s: float, what: str) -> tuple[str, Any]:
        topic, msg = get_from(self.bus.inbox, timeout_s=timeout_s, what=what)
        if topic.name == "odom":
            self.odoms[msg.stamp_ns // TICK_NS] = msg
            self.odom_copies.setdefault(msg.stamp_ns // TICK_NS, []).append(msg)
        elif topic.name == "scan":
            self.scans.setdefault(msg.stamp_ns // TICK_NS, []).append(msg)
        elif topic.name == "events":
            self.events.append(msg)
        return topic.name, msg

    def next_odom(self, *, timeout_s: float = START_S) -> Odometry:
        while True:
            name, msg = self.next(timeout_s=timeout_s, what="odom from the simulator")
            if name == "odom":
                return msg  # type: ignore[no-any-return]

    def send(self, stamp_ns: int, v: float, w: float) -> None:
        self.cmd.put(VelocityCommand(stamp_ns=stamp_ns, linear_mps=v, angular_radps=w))

    def drive(self, commands: Sequence[Command]) -> list[Odometry]:
        """Answer ticks 0..n-1 with ``commands``; the odometry of ticks 0..n."""
        n = len(commands)
        while True:
            odom = self.next_odom()
            k = odom.stamp_ns // TICK_NS
            if k < n:
                self.send(odom.stamp_ns, *commands[k])
            elif k == n:
                return [self.odoms[i] for i in range(n + 1)]

    def scan(self, tick: int, *, timeout_s: float = 10) -> LaserScan:
        """The (first) scan of ``tick``; it may arrive after that tick's odometry, since
        each subscriber's callbacks run on their own Zenoh thread."""
        while tick not in self.scans:
            self.next(timeout_s=timeout_s, what=f"the scan of tick {tick}")
        return self.scans[tick][0]

    def wait_event(self, pred: Callable[[Event], bool], *, timeout_s: float) -> Event:
        while True:
            for ev in self.events:
                if pred(ev):
                    return ev
            self.next(timeout_s=timeout_s, what="a collision event")


@pytest.fixture
def driver(bus: Bus) -> Driver:
    return Driver(bus)


def start_sim(service: Callable[..., Any], *args: str) -> Any:
    return service("sim", "--await", "pytest", *args)


@pytest.mark.timeout(60)
def test_straight_line_moves_one_metre(driver: Driver, service: Callable[..., Any]) -> None:
    start_sim(service)
    odom = driver.drive([(0.2, 0.0)] * 50 + [(0.0, 0.0)] * 5)
    assert odom[0].x_m == pytest.approx(0.5, abs=1e-6)
    dist = math.hypot(odom[-1].x_m - odom[0].x_m, odom[-1].y_m - odom[0].y_m)
    assert dist == pytest.approx(1.0, abs=0.02), f"moved {dist:.4f} m"
    assert [o.stamp_ns for o in odom] == [k * TICK_NS for k in range(56)]


@pytest.mark.timeout(60)
def test_quarter_turn(driver: Driver, service: Callable[..., Any]) -> None:
    start_sim(service)
    odom = driver.drive([(0.0, math.pi / 2)] * 10 + [(0.0, 0.0)] * 5)
    turned = odom[-1].yaw_rad - odom[0].yaw_rad
    assert turned == pytest.approx(math.pi / 2, abs=0.03), f"turned {turned:.4f} rad"


@pytest.mark.timeout(60)
def test_scan_agrees_with_wall_geometry(driver: Driver, service: Callable[..., Any]) -> None:
    cfg = load_config(deploy_path("sim.toml"), SimConfig)
    start_sim(service)
    odom = driver.drive([(0.0, 0.0)])
    scan = driver.scan(0)
    boxes = wall_boxes(load_maze(None), cfg.wall_thickness_m)
    angles = odom[0].yaw_rad + np.asarray(scan.angles_rad())
    exact = cast_rays(boxes, odom[0].x_m, odom[0].y_m, angles,
                      range_min_m=scan.range_min_m, range_max_m=scan.range_max_m)
    ranges = np.asarray(scan.ranges_m)
    hit = np.isfinite(exact)
    sigma = cfg.lidar_noise_sigma_m
    within = np.abs(ranges[hit] - exact[hit]) <= 3 * sigma
    assert within.mean() >= 0.99, f"{(~within).sum()} of {hit.sum()} rays beyond 3 sigma"
    assert np.all(ranges[~hit] == scan.range_max_m + 1.0)
    # West and south walls of the start cell: 0.5 m to the centre line, 0.475 m to the face.
    assert scan.ranges_m[180] == pytest.approx(0.5 - cfg.wall_thickness_m / 2, abs=3 * sigma)
    assert scan.ranges_m[270] == pytest.approx(0.5 - cfg.wall_thickness_m / 2, abs=3 * sigma)


@pytest.mark.timeout(60)
def test_driving_into_a_wall_publishes_a_collision(driver: Driver,
                                                   service: Callable[..., Any]) -> None:
    start_sim(service)
    driver.drive([(-0.2, 0.0)] * 30)  # backwards into the west wall 0.37 m behind
    ev = driver.wait_event(lambda e: e.kind == "collision", timeout_s=10)
    assert ev.source == "sim" and ev.cell == (0, 0)
    assert ev.x_m == pytest.approx(0.13, abs=0.02)
    assert 15 * TICK_NS <= ev.stamp_ns <= 25 * TICK_NS


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_two_lockstep_runs_give_identical_odometry(bus: Bus,
                                                   service: Callable[..., Any]) -> None:
    driver = Driver(bus)
    commands = [(0.05 + 0.005 * k, 1.2 * math.sin(k / 4)) for k in range(30)]
    runs = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        sim = start_sim(service)
        runs.append((driver.drive(commands), [driver.scan(k) for k in range(31)]))
        sim.popen.send_signal(sig)  # either signal is a clean stop
        assert sim.popen.wait(timeout=15) == 0, sim.log_text()[-2000:]
        sim.stop()
        # Forget the first run's messages (its last tick may still be in flight).
        driver.odoms.clear()
        driver.scans.clear()
        while not bus.inbox.empty():
            bus.inbox.get_nowait()
    assert runs[0][0] == runs[1][0]
    assert runs[0][1] == runs[1][1]
    assert runs[0][0][-1].x_m != runs[0][0][0].x_m


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_watchdog_stops_the_robot_in_realtime(driver: Driver,
                                              service: Callable[..., Any]) -> None:
    # The watchdog is 0.5 s of simulation time: the last command (tick L, applied at tick L,
    # or L + 1 when it arrives a tick late) still drives the robot at L + 0.3, 0.4 and 0.5 s;
    # the wheels are stopped at L + 0.5 s (L + 0.6 s if late), so the robot stands still by
    # L + 0.7 s. A 0.4 s or a 0.7 s watchdog fails. Times are odometry stamps (simulation
    # time), never the wall clock. After the stop the robot rocks back ~2 mm for one tick.
    last = 6  # the last commanded tick
    end = last + 10
    start_sim(service, "--mode", "realtime")  # --await pytest: tick 0 is not missed
    commanded: list[int] = []
    while True:
        odom = driver.next_odom()
        k = odom.stamp_ns // TICK_NS
        if k <= last:
            driver.send(odom.stamp_ns, 0.2, 0.0)
            commanded.append(k)
        if k >= end:
            break
    assert commanded == list(range(last + 1)), f"commanded ticks {commanded}, awaited 0..{last}"

    def at(dt_ticks: int) -> Odometry:
        k = last + dt_ticks
        got = driver.odoms.get(k)
        assert got is not None, (f"no odometry stamped {k * TICK_NS / 1e9:.1f} s (awaited "
                                 f"last command + {dt_ticks / 10:.1f} s); got ticks "
                                 f"{sorted(driver.odoms)}")
        assert got.stamp_ns == k * TICK_NS
        return got

    for dt in (3, 4, 5):
        v = at(dt).v_mps
        assert v == pytest.approx(0.2, abs=0.02), \
            f"speed {v:.3f} m/s at last command + {dt / 10:.1f} s: stopped before the watchdog"
    stopped = [at(dt) for dt in range(7, end - last + 1)]
    speeds = [round(o.v_mps, 4) for o in stopped]
    assert all(abs(o.v_mps) < 0.02 for o in stopped), \
        f"speeds from last command + 0.7 s: {speeds}: the watchdog did not stop the robot"
    drift = stopped[-1].x_m - stopped[0].x_m
    assert abs(drift) < 0.005, f"moved {drift:+.4f} m from last command + 0.7 s to + 1.0 s"


@pytest.mark.timeout(60)
def test_resend_malformed_clamped_and_maze(driver: Driver, bus: Bus,
                                           service: Callable[..., Any]) -> None:
    sim = start_sim(service, "--resend-s", "0.3")
    first = driver.next_odom()
    assert first.stamp_ns == 0
    # Garbage on cmd_vel is dropped and counted, the simulator carries on.
    driver.cmd.put_raw(b"not json")
    driver.cmd.put_raw(b'{"stamp_ns": 0, "linear_mps": "fast", "angular_radps": 0}')
    # Tick 0 unanswered: published again, byte-identical.
    again = driver.next_odom(timeout_s=10)
    assert again == first
    while len(driver.scans.get(0, [])) < 2:
        driver.next(timeout_s=10, what="the scan of tick 0 twice")
    assert driver.scans[0][0] == driver.scans[0][1]
    # The true maze is served.
    info = bus.fetch(T.MAZE, timeout_s=5)
    assert info == load_maze(None).to_info()
    # Out-of-range commands are clamped and counted.
    odom = driver.drive([(1.0, 0.0)] * 10)
    assert max(o.v_mps for o in odom) <= 0.22 + 0.005
    assert odom[-1].v_mps == pytest.approx(0.22, abs=0.005)
    assert sim.stop() == 0, sim.log_text()[-2000:]
    log = sim.log_text()
    assert "10 clamped" in log and "2 malformed" in log, log[-2000:]
    assert "sim: 10 ticks" in log, log[-2000:]
