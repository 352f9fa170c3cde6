"""The controller's pure core against a kinematic unicycle: no Zenoh, simulation time only."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mazebot.common.config import load_config
from mazebot.common.errors import ConfigError
from mazebot.common.messages import Odometry, Plan, PlanStatus
from mazebot.services.controller.core import (
    Command,
    ControlInputs,
    Controller,
    ControllerConfig,
    carrot_point,
    cross_track_m,
)
from mazebot.services.controller.metrics import cross_track, time_per_cell_s
from mazebot.services.controller.pid import PID, PIDGains, wrap_angle
from tests.unicycle import Unicycle

TICK_NS = 100_000_000
DEFAULT = ControllerConfig()


@dataclass
class Trace:
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    commands: list[Command] = field(default_factory=list)


def inputs(stamp_ns: int, robot: Unicycle, wx: float, wy: float, *,
           status: PlanStatus = "exploring", odom_ns: int | None = None,
           plan_ns: int | None = None) -> ControlInputs:
    return ControlInputs(stamp_ns=stamp_ns, x_m=robot.x_m, y_m=robot.y_m,
                         yaw_rad=robot.yaw_rad,
                         odom_stamp_ns=stamp_ns if odom_ns is None else odom_ns,
                         status=status, next_x_m=wx, next_y_m=wy,
                         plan_stamp_ns=stamp_ns if plan_ns is None else plan_ns)


def drive(robot: Unicycle, wx: float, wy: float, *, ticks: int,
          cfg: ControllerConfig = DEFAULT) -> Trace:
    """Run the controller on the unicycle towards one waypoint for ``ticks`` ticks."""
    ctl = Controller(cfg)
    trace = Trace()
    for k in range(ticks):
        cmd = ctl.step(inputs(k * TICK_NS, robot, wx, wy))
        trace.poses.append((robot.x_m, robot.y_m, robot.yaw_rad))
        trace.commands.append(cmd)
        robot.step(cmd.linear_mps, cmd.angular_radps, TICK_NS / 1e9)
    trace.poses.append((robot.x_m, robot.y_m, robot.yaw_rad))
    return trace


# ----- PID ---------------------------------------------------------------------------------
def test_pid_trapezoid_derivative_antiwindup_and_saturation() -> None:
    pid = PID(PIDGains(kp=1.0, ki=2.0, kd=0.5), limit=10.0)
    assert pid.update(1.0, 0.1) == pytest.approx(1.0)  # first step: no I, no D kick
    assert pid.d_term == 0.0 and pid.integral == 0.0
    pid.update(3.0, 0.1)
    assert pid.integral == pytest.approx((1.0 + 3.0) / 2 * 0.1)  # trapezoid
    assert pid.d_term == pytest.approx(0.5 * (3.0 - 1.0) / 0.1)  # its own error
    assert pid.p_term + pid.i_term + pid.d_term == pytest.approx(3.0 + 0.4 + 10.0)
    assert pid.output == 10.0  # saturated
    held = pid.integral
    pid.update(20.0, 0.1)  # P term 20 beyond the limit: no integration (anti-windup)
    assert pid.integral == held and pid.output == 10.0
    pid.update(20.0, 0.0)  # dt <= 0: nothing integrated nor differentiated again
    assert pid.integral == held
    pid.reset()
    assert pid.integral == 0.0 and pid.prev_error is None


def test_pid_wrapped_error_has_no_kick_across_pi() -> None:
    pid = PID(PIDGains(kp=0.0, ki=1.0, kd=1.0), limit=100.0, wrap=True)
    pid.update(math.pi - 0.01, 0.1)
    pid.update(-math.pi + 0.01, 0.1)  # crossed +-pi: a 0.02 rad change, not -2pi
    assert pid.d_term == pytest.approx(0.02 / 0.1)
    assert abs(pid.integral) == pytest.approx(math.pi * 0.1, abs=1e-6)  # +-pi: same angle


def test_wrap_angle() -> None:
    for a in (0.0, 1.0, -3.0, 3.0 * math.pi, -7.5, 100.0):
        w = wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


# ----- reaching a waypoint: no overshoot, turning first when it is behind --------------------
@pytest.mark.parametrize("accel", [0.0, 0.5], ids=["ideal", "accel-limited"])
def test_waypoint_1m_ahead_from_rest_is_reached_without_overshoot(accel: float) -> None:
    robot = Unicycle(0.0, 0.0, 0.0, max_linear_accel_mps2=accel)
    trace = drive(robot, 1.0, 0.0, ticks=150)
    xs = [p[0] for p in trace.poses]
    assert max(xs) - 1.0 < 0.05, f"overshoot {max(xs) - 1.0:.3f} m"
    assert math.hypot(robot.x_m - 1.0, robot.y_m) <= DEFAULT.reached_tolerance_m + 0.02
    assert trace.commands[-1].mode == "hold"
    assert trace.commands[-1].linear_mps == 0.0 == trace.commands[-1].angular_radps
    assert max(abs(p[1]) for p in trace.poses) < 1e-9  # straight ahead: no lateral motion


def test_pid_loops_alone_do_not_overshoot_1m() -> None:
    # No hold zone: the distance loop itself settles on the point (projection unwinds it).
    cfg = ControllerConfig(reached_tolerance_m=0.0)
    robot = Unicycle(0.0, 0.0, 0.0)
    trace = drive(robot, 1.0, 0.0, ticks=200, cfg=cfg)
    assert max(p[0] for p in trace.poses) - 1.0 < 0.05
    assert math.hypot(robot.x_m - 1.0, robot.y_m) < 0.02


def test_waypoint_behind_is_reached_by_turning_first() -> None:
    robot = Unicycle(0.0, 0.0, 0.0)
    trace = drive(robot, -1.0, 0.0, ticks=200)
    modes = [c.mode for c in trace.commands]
    first_moving = next(i for i, c in enumerate(trace.commands) if c.linear_mps > 0)
    assert first_moving > 0 and all(m == "turn" for m in modes[:first_moving])
    assert all(abs(c.angular_radps) > 0.5 for c in trace.commands[:first_moving])
    # heading priority visible: slow (<= max/4) while the error is above 30 deg
    for c in trace.commands:
        if abs(c.heading_error_rad) > math.radians(30) and c.mode != "hold":
            assert c.linear_mps <= DEFAULT.max_linear_mps / 4 + 1e-12
    assert "priority" in modes and "track" in modes
    assert modes.index("turn") < modes.index("priority") < modes.index("track")
    assert math.hypot(robot.x_m + 1.0, robot.y_m) <= DEFAULT.reached_tolerance_m + 0.02
    # it never drove away from the waypoint (no reversing, no forward motion while behind)
    assert max(p[0] for p in trace.poses) < 0.005


@pytest.mark.parametrize("deg", [179.0, -179.0])
def test_target_at_179_deg_turns_the_short_way(deg: float) -> None:
    a = math.radians(deg)
    robot = Unicycle(0.0, 0.0, 0.0)
    trace = drive(robot, math.cos(a), math.sin(a), ticks=60)
    sign = math.copysign(1.0, deg)
    turning = [c.angular_radps for c in trace.commands if c.mode == "turn"]
    assert turning and all(math.copysign(1.0, w) == sign for w in turning)
    # total rotation: about 179 deg one way, never the 181 deg the other way
    total = sum(c.angular_radps for c in trace.commands) * 0.1
    assert abs(total) < math.radians(185) and math.copysign(1.0, total) == sign
    assert abs(wrap_angle(robot.yaw_rad - a)) < math.radians(10)


def test_watchdog_zero_command_on_stale_odom_or_plan_in_simulation_time() -> None:
    ctl = Controller()
    robot = Unicycle(0.0, 0.0, 0.0)
    assert ctl.step(inputs(0, robot, 1.0, 0.0)).linear_mps > 0
    fresh = ctl.step(inputs(5 * TICK_NS, robot, 1.0, 0.0, plan_ns=0))  # exactly 0.5 s old
    assert fresh.mode != "watchdog" and fresh.linear_mps > 0
    stale_plan = ctl.step(inputs(6 * TICK_NS, robot, 1.0, 0.0, plan_ns=0))
    assert stale_plan.mode == "watchdog"
    assert stale_plan.linear_mps == 0.0 == stale_plan.angular_radps
    stale_odom = ctl.step(inputs(20 * TICK_NS, robot, 1.0, 0.0, odom_ns=14 * TICK_NS))
    assert stale_odom.mode == "watchdog" and stale_odom.linear_mps == 0.0
    assert ctl.distance.integral == 0.0 and ctl.distance.prev_error is None  # reset
    resumed = ctl.step(inputs(21 * TICK_NS, robot, 1.0, 0.0))
    assert resumed.mode == "track" and resumed.linear_mps > 0


@pytest.mark.parametrize("status", ["reached", "no_path"])
def test_stop_on_reached_and_no_path(status: PlanStatus) -> None:
    ctl = Controller()
    robot = Unicycle(0.0, 0.0, 0.0)
    for k in range(5):
        assert ctl.step(inputs(k * TICK_NS, robot, 2.0, 0.5)).linear_mps > 0
    cmd = ctl.step(inputs(5 * TICK_NS, robot, 2.0, 0.5, status=status))
    assert cmd.mode == status and cmd.linear_mps == 0.0 and cmd.angular_radps == 0.0
    assert cmd.distance_error_m == pytest.approx(math.hypot(2.0, 0.5))
    assert ctl.distance.integral == 0.0 and ctl.heading.prev_error is None


def test_no_plan_yet_is_a_zero_command() -> None:
    odom = Odometry(stamp_ns=0, x_m=0.5, y_m=0.5, yaw_rad=0.0)
    cmd = Controller().step(ControlInputs.from_messages(0, odom, None))
    assert cmd.mode == "no_plan" and cmd.linear_mps == 0.0 == cmd.angular_radps


def test_loops_reset_on_a_new_waypoint() -> None:
    ctl = Controller()
    robot = Unicycle(0.0, 0.0, 0.0)
    for k in range(30):
        cmd = ctl.step(inputs(k * TICK_NS, robot, 1.0, 0.0))
        robot.step(cmd.linear_mps, cmd.angular_radps, 0.1)
    assert ctl.distance.prev_error is not None
    ctl.step(inputs(30 * TICK_NS, robot, robot.x_m + 0.5, 1.0))
    # first step on the new waypoint: no derivative kick, nothing integrated yet
    assert ctl.distance.d_term == 0.0 and ctl.heading.d_term == 0.0
    assert ctl.distance.integral == 0.0


def test_dt_comes_from_stamps() -> None:
    ctl = Controller(ControllerConfig(distance=PIDGains(kp=0.1, ki=1.0, kd=0.0)))
    robot = Unicycle(0.0, 0.0, 0.0)
    ctl.step(inputs(0, robot, 1.0, 0.0))
    ctl.step(inputs(250_000_000, robot, 1.0, 0.0))  # 0.25 s later, not the nominal 0.1 s
    assert ctl.distance.integral == pytest.approx(1.0 * 0.25)
    ctl.step(inputs(250_000_000, robot, 1.0, 0.0))  # same stamp again: dt 0, no integration
    assert ctl.distance.integral == pytest.approx(0.25)
    # Time going backwards (a restarted simulator): the loops start again, then integrate
    # with the stamps from there.
    ctl.step(inputs(0, robot, 1.0, 0.0))
    assert ctl.distance.integral == 0.0
    ctl.step(inputs(100_000_000, robot, 1.0, 0.0))
    assert ctl.distance.integral == pytest.approx(0.1)


@settings(max_examples=150, deadline=None)
@given(x=st.floats(-5, 5), y=st.floats(-5, 5), yaw=st.floats(-10, 10),
       wx=st.floats(-5, 5), wy=st.floats(-5, 5),
       gains=st.tuples(*[st.floats(0, 20)] * 6), steps=st.integers(1, 12),
       dts=st.lists(st.integers(-50_000_000, 400_000_000), min_size=12, max_size=12))
def test_commands_never_exceed_limits(x: float, y: float, yaw: float, wx: float, wy: float,
                                      gains: tuple[float, ...], steps: int,
                                      dts: list[int]) -> None:
    cfg = ControllerConfig(distance=PIDGains(kp=gains[0], ki=gains[1], kd=gains[2]),
                           heading=PIDGains(kp=gains[3], ki=gains[4], kd=gains[5]))
    ctl = Controller(cfg)
    robot = Unicycle(x, y, yaw)
    stamp = 1_000_000_000
    for k in range(steps):
        stamp = max(0, stamp + dts[k])
        cmd = ctl.step(inputs(stamp, robot, wx, wy))
        assert 0.0 <= cmd.linear_mps <= cfg.max_linear_mps
        assert abs(cmd.angular_radps) <= cfg.max_angular_radps
        assert math.isfinite(cmd.distance_error_m) and math.isfinite(cmd.heading_error_rad)
        assert -math.pi <= cmd.heading_error_rad <= math.pi
        cmd.to_message(stamp)  # a valid (finite) VelocityCommand
        robot.step(cmd.linear_mps, cmd.angular_radps, 0.1)


# ----- a traversal with the planner's hand-over semantics ---------------------------------
SEED_TRAVERSAL = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4),
                  (1, 4), (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (3, 6), (3, 5), (4, 5),
                  (4, 4)]


def centre(c: tuple[int, int]) -> tuple[float, float]:
    return c[0] + 0.5, c[1] + 0.5


def traverse(cells: list[tuple[int, int]], *, accel: float = 0.5,
             arrival_m: float = 0.1) -> tuple[list[Odometry], list[Plan]]:
    """Emulate the planner: the waypoint is the current cell centre until the robot is
    within ``arrival_m`` of it, then the next one; ``reached`` at the last."""
    ctl = Controller()
    x0, y0 = centre(cells[0])
    robot = Unicycle(x0, y0, 0.0, max_linear_accel_mps2=accel,
                     max_angular_accel_radps2=10 * accel)
    idx, status = 0, "exploring"
    odoms: list[Odometry] = []
    plans: list[Plan] = []
    for k in range(3000):
        stamp = k * TICK_NS
        wx, wy = centre(cells[idx])
        if status == "exploring" and math.hypot(robot.x_m - wx, robot.y_m - wy) < arrival_m:
            if idx == len(cells) - 1:
                status = "reached"
            else:
                idx += 1
                wx, wy = centre(cells[idx])
        arrived = cells[idx if status == "reached" else max(0, idx - 1)]
        odom = Odometry(stamp_ns=stamp, x_m=robot.x_m, y_m=robot.y_m, yaw_rad=robot.yaw_rad)
        plan = Plan(stamp_ns=stamp, status=status, path=cells[idx:], next_x_m=wx,
                    next_y_m=wy, planner="test", cell=cells[idx], arrived=arrived)
        odoms.append(odom)
        plans.append(plan)
        cmd = ctl.step(ControlInputs.from_messages(stamp, odom, plan))
        if status == "reached":
            break
        robot.step(cmd.linear_mps, cmd.angular_radps, 0.1)
    assert status == "reached", "the traversal did not finish in 3000 ticks"
    return odoms, plans


def test_seed_traversal_tracks_the_segments_between_cell_centres() -> None:
    odoms, plans = traverse(SEED_TRAVERSAL)
    xt = cross_track(odoms, plans)
    assert xt.mean_m <= 0.03, f"cross-track mean {xt.mean_m:.3f} m"
    assert xt.max_m <= 0.11, f"cross-track max {xt.max_m:.3f} m"
    per_cell = time_per_cell_s(plans)
    assert len(per_cell) == len(SEED_TRAVERSAL) - 1
    assert max(per_cell) < 8.0, per_cell


def test_lookahead_reduces_cross_track_versus_aiming_at_the_waypoint() -> None:
    # Corner: arriving 0.1 m short of (1.5, 0.5) heading east, next centre (1.5, 1.5).
    seg = ((1.5, 0.5), (1.5, 1.5))
    for lookahead, bound in ((0.2, 0.06), (0.0, 0.1)):
        ctl = Controller(ControllerConfig(lookahead_m=lookahead))
        robot = Unicycle(1.4, 0.5, 0.0)
        errs = []
        ctl.step(inputs(0, robot, 1.5, 0.5))  # the previous waypoint, the segment start
        for k in range(1, 80):
            cmd = ctl.step(inputs(k * TICK_NS, robot, *seg[1]))
            robot.step(cmd.linear_mps, cmd.angular_radps, 0.1)
            if robot.y_m > 0.9:
                errs.append(cross_track_m(*seg[0], *seg[1], robot.x_m, robot.y_m))
        assert errs and max(errs) < bound, (lookahead, max(errs))


def test_carrot_point_and_cross_track() -> None:
    assert carrot_point(0, 0, 1, 0, 0.2, 0.1, lookahead_m=0.3) == pytest.approx((0.5, 0.0))
    assert carrot_point(0, 0, 1, 0, 0.9, 0.1, lookahead_m=0.3) == pytest.approx((1.0, 0.0))
    assert carrot_point(0, 0, 1, 0, -0.5, 0.0, lookahead_m=0.3) == pytest.approx((0.3, 0.0))
    assert carrot_point(0, 0, 1, 0, 0.2, 0.1, lookahead_m=0.0) == (1, 0)
    assert cross_track_m(0, 0, 1, 0, 0.5, 0.2) == pytest.approx(0.2)
    assert cross_track_m(0, 0, 1, 0, 2.0, 0.0) == pytest.approx(1.0)


# ----- configuration ---------------------------------------------------------------------
def test_deploy_config_holds_the_report_defaults() -> None:
    from mazebot.common.config import deploy_path

    cfg = load_config(deploy_path("controller.toml"), ControllerConfig)
    assert cfg == ControllerConfig()
    assert (cfg.distance.kp, cfg.distance.ki, cfg.distance.kd) == (1.5, 0.5, 0.5)
    assert (cfg.heading.kp, cfg.heading.ki, cfg.heading.kd) == (1.5, 0.0, 0.5)
    assert (cfg.dt_s, cfg.max_linear_mps, cfg.max_angular_radps) == (0.1, 0.22, 2.84)


@pytest.mark.parametrize("text, field_name", [
    ("max_linear_mps = -1.0\n", "max_linear_mps"),
    ("[distance]\nkp = 1.0\nkq = 2.0\n", "kq"),
    ("bogus = 1\n", "bogus"),
])
def test_bad_config_names_file_and_field(tmp_path: object, text: str, field_name: str) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "controller.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p, ControllerConfig)
    assert str(p) in str(e.value) and field_name in str(e.value)


def test_command_round_trips_as_velocity_command() -> None:
    from mazebot.common.messages import VelocityCommand, decode, encode

    cmd = Command(linear_mps=0.1, angular_radps=-0.2, distance_error_m=0.7,
                  heading_error_rad=0.3, mode="priority")
    msg = decode(encode(cmd.to_message(42)), VelocityCommand)
    assert msgspec.structs.asdict(msg) == {"stamp_ns": 42, "linear_mps": 0.1,
                                           "angular_radps": -0.2, "distance_error_m": 0.7,
                                           "heading_error_rad": 0.3}


def test_cross_track_is_measured_against_the_segment_driven_across_a_mid_move_replan() -> None:
    """A replan turns the waypoint from east to north while the robot is still at its start
    cell: the segment driven starts at the cell it departed, not at the old waypoint (which
    read as 0.7 m off track, though the robot is on its line)."""
    def plan(stamp: int, wx: float, wy: float) -> Plan:
        return Plan(stamp_ns=stamp, status="exploring", path=[(0, 0), (1, 0)], next_x_m=wx,
                    next_y_m=wy, planner="test", cell=(0, 0), arrived=(0, 0))

    plans = [plan(0, 1.5, 0.5), plan(1, 0.5, 1.5), plan(2, 0.5, 1.5)]
    odoms = [Odometry(stamp_ns=k, x_m=0.52, y_m=0.5 + 0.1 * k, yaw_rad=0.0) for k in range(3)]
    xt = cross_track(odoms, plans)
    assert len(xt.errors_m) == 3 and xt.max_m == pytest.approx(0.02, abs=1e-9), xt
