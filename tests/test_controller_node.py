"""The controller process through a real router: the test is the simulator (a kinematic
unicycle stepping only when the tick's cmd_vel arrives) and the planner (cell-centre
waypoints handed over within 0.1 m)."""

from __future__ import annotations

import math

import pytest

from mazebot.common import topics as T
from mazebot.common.bus import Bus
from mazebot.common.messages import Event, Odometry, Plan, VelocityCommand
from tests.helpers import Proc, get_from, wait_until
from tests.unicycle import Unicycle

TICK_NS = 100_000_000
CELLS = [(0, 0), (1, 0), (1, 1)]


def centre(c: tuple[int, int]) -> tuple[float, float]:
    return c[0] + 0.5, c[1] + 0.5


def join(bus: Bus, proc: Proc) -> tuple[object, object]:
    """Subscribe to the controller's outputs, wait until it is alive and hears us."""
    bus.subscribe_many((T.CMD_VEL, T.EVENTS))  # one subscriber: the controller's order
    odom_pub = bus.publisher(T.ODOM)
    plan_pub = bus.publisher(T.PLANNER)
    proc.wait_for_line("controller ready", timeout_s=20)
    assert not bus.wait_alive(["controller"], timeout_s=10), "controller liveliness token"
    wait_until(lambda: odom_pub.matching() and plan_pub.matching(), timeout_s=10,
               what="the controller's odom and planner subscriptions to match")
    return odom_pub, plan_pub


def next_command(bus: Bus, stamp_ns: int) -> VelocityCommand:
    """The next cmd_vel (events before it are skipped); it must carry ``stamp_ns``."""
    while True:
        topic, msg = get_from(bus.inbox, timeout_s=10, what=f"cmd_vel stamped {stamp_ns}")
        if topic is T.CMD_VEL:
            assert msg.stamp_ns == stamp_ns, f"cmd_vel stamped {msg.stamp_ns}, want {stamp_ns}"
            return msg


def plan_msg(stamp: int, status: str, idx: int, arrived: int) -> Plan:
    wx, wy = centre(CELLS[idx])
    return Plan(stamp_ns=stamp, status=status, path=CELLS[idx:], next_x_m=wx, next_y_m=wy,
                planner="test", cell=CELLS[idx], arrived=CELLS[arrived])


@pytest.mark.system
@pytest.mark.timeout(90)
def test_lockstep_node_drives_a_unicycle_through_cell_centres(bus: Bus, service) -> None:
    proc = service("controller")
    odom_pub, plan_pub = join(bus, proc)
    robot = Unicycle(0.5, 0.5, 0.0, max_linear_accel_mps2=0.5, max_angular_accel_radps2=5.0)
    idx, arrived, status = 0, 0, "exploring"
    worst_xt = 0.0
    commands: list[VelocityCommand] = []
    for k in range(400):
        stamp = k * TICK_NS
        wx, wy = centre(CELLS[idx])
        if status == "exploring" and math.hypot(robot.x_m - wx, robot.y_m - wy) < 0.1:
            arrived = idx
            if idx == len(CELLS) - 1:
                status = "reached"
            else:
                idx += 1
        odom = Odometry(stamp_ns=stamp, x_m=robot.x_m, y_m=robot.y_m, yaw_rad=robot.yaw_rad)
        plan = plan_msg(stamp, status, idx, arrived)
        # the order the pipeline gives: odom first, then the planner's answer
        odom_pub.put(odom)
        if k == 3:
            odom_pub.put_raw(b'{"stamp_ns": -1, "x_m": "nan"}')  # must not kill it
        plan_pub.put(plan)
        cmd = next_command(bus, stamp)
        commands.append(cmd)
        if k == 5:  # the simulator re-sends tick 5: the same answer, not a new one
            odom_pub.put(odom)
            assert next_command(bus, stamp) == cmd
        if status == "reached":
            assert cmd.linear_mps == 0.0 == cmd.angular_radps
            break
        assert 0.0 <= cmd.linear_mps <= 0.22 and abs(cmd.angular_radps) <= 2.84
        robot.step(cmd.linear_mps, cmd.angular_radps, TICK_NS / 1e9)
        if idx == 2:  # on the segment (1.5, 0.5) -> (1.5, 1.5)
            worst_xt = max(worst_xt, abs(robot.x_m - 1.5))
    assert status == "reached", f"not at the goal after 400 ticks: {robot}"
    assert worst_xt < 0.11, f"cross-track {worst_xt:.3f} m on the second segment"
    assert any(c.distance_error_m > 0.5 for c in commands)  # errors are filled in
    assert any(abs(c.heading_error_rad) > 0.5 for c in commands)
    code = proc.stop()
    assert code == 0, proc.log_text()[-2000:]
    log = proc.log_text()
    assert "dropped malformed Odometry on test/odom" in log


@pytest.mark.system
@pytest.mark.timeout(60)
def test_realtime_node_answers_each_odom_and_its_watchdog_stops(bus: Bus, service) -> None:
    proc = service("controller", "--realtime")
    odom_pub, plan_pub = join(bus, proc)

    def odom(k: int) -> Odometry:
        return Odometry(stamp_ns=k * TICK_NS, x_m=0.5, y_m=0.5, yaw_rad=0.0)

    odom_pub.put(odom(0))  # no plan yet: zero command
    cmd = next_command(bus, 0)
    assert cmd.linear_mps == 0.0 == cmd.angular_radps
    plan_pub.put(Plan(stamp_ns=1 * TICK_NS, status="exploring", path=[(0, 0), (1, 0)],
                      next_x_m=1.5, next_y_m=0.5, planner="test"))
    # Odometry and plans reach the controller on separate subscribers, so the plan may
    # come after the next odometry: odometry of tick 1 again (realtime answers every one)
    # until the controller acts on the plan.
    for _ in range(50):
        odom_pub.put(odom(1))
        if next_command(bus, TICK_NS).linear_mps > 0.0:
            break
    else:
        raise AssertionError("the controller never acted on the plan of tick 1")
    for k in range(2, 7):  # the plan of tick 1 stays fresh for 0.5 s
        odom_pub.put(odom(k))
        cmd = next_command(bus, k * TICK_NS)
        assert cmd.linear_mps > 0.0, f"tick {k}: {cmd}"
    odom_pub.put(odom(7))  # 0.6 s after the plan: the watchdog stops the robot
    cmd = next_command(bus, 7 * TICK_NS)
    assert cmd.linear_mps == 0.0 == cmd.angular_radps
    event = None
    for _ in range(20):
        topic, msg = get_from(bus.inbox, timeout_s=10, what="the controller's timeout event")
        if topic is T.EVENTS:
            event = msg
            break
    assert isinstance(event, Event) and event.kind == "timeout" and event.source == "controller"
    code = proc.stop()
    assert code == 0, proc.log_text()[-2000:]

