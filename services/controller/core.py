"""The controller's pure core: the seed's two PID loops turned into a waypoint follower.

One :meth:`Controller.step` per tick turns the robot's pose and the planner's waypoint into
a body-frame velocity command. Time is the stamps on the inputs (simulation time), never the
wall clock. Frames: REP-103 map frame, yaw counter-clockwise from +x.

What is the seed's (docs/seed.md#pid-control, docs/seed.md#heading-priority,
docs/seed.md#gains) and what differs, on purpose (docs/seed.md#what-we-do-differently):

- **Two PID loops, the seed's gains** (distance 1.5/0.5/0.5, heading 1.5/0/0.5), trapezoidal
  integral, integration only while the P term is inside the limit, saturation to 0.22 m/s and
  2.84 rad/s. The heading D term is the derivative of the heading error (the seed used
  ``D_linear``: a bug). ``dt`` is the stamp difference, not a constant 0.1 s.
- **Heading priority** as the seed: linear velocity / 4 while |heading error| > 30 deg.
  Added: while the waypoint is behind (|heading error| > 90 deg) the linear command is 0, so
  the robot turns on the spot first and never reverses.
- **Projected distance** (not in the seed): the distance loop acts on the distance to the
  waypoint projected on the robot's heading, ``d * cos(heading error to the waypoint)``, so the
  robot does not drive away from the waypoint while it turns, and a pass beyond the waypoint
  gives a negative error that unwinds the integral instead of pushing on. The Euclidean
  distance is what the command reports (``distance_error_m``) and what "reached" tests.
- **Segment tracking** (not in the seed): the heading loop steers to a point ``lookahead_m``
  ahead on the straight segment from the previous waypoint (a cell centre) to the current one,
  so the robot drives along the segments between cell centres instead of cutting corners
  (the planner hands over the next waypoint as soon as the robot is within its arrival
  tolerance, 0.1 m short of the centre). ``lookahead_m = 0`` aims straight at the waypoint, as
  the seed.
- **Reached / reset**: within ``reached_tolerance_m`` of the waypoint the command is zero (the
  bearing of a point under the robot is meaningless); keep it below the planner's arrival
  tolerance or the robot stops short of arriving. Both loops reset on a new waypoint, on any
  stop, and after a stamp gap longer than the watchdog.
- **Speed run** (the competition task, ``Plan.phase == "speed_run"``): the robot follows the
  plan's segment (``from`` -> waypoint) with a motion profile (:mod:`.profile`) instead of
  the PID loops.
- **Stops**: zero command on plan status ``reached`` and ``no_path``, before the first plan,
  and (watchdog) when the odometry or the plan is older than ``watchdog_s`` of simulation time.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec

from mazebot.common.messages import Odometry, Plan, PlanStatus, VelocityCommand

from .pid import PID, PIDGains, saturate, wrap_angle
from .profile import ProfileConfig, SegmentFollower

NS_PER_S = 1_000_000_000

Mode = Literal["track", "priority", "turn", "hold", "reached", "no_path", "no_plan",
               "watchdog"]
#: Modes whose command is zero and which reset the loops.
STOP_MODES: frozenset[str] = frozenset({"hold", "reached", "no_path", "no_plan", "watchdog"})


class ControllerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Gains and limits (``deploy/controller.toml``). Defaults are the seed's
    (docs/seed.md#gains)."""

    distance: PIDGains = PIDGains(kp=1.5, ki=0.5, kd=0.5)
    heading: PIDGains = PIDGains(kp=1.5, ki=0.0, kd=0.5)
    #: nominal tick (s): used only for the first step, the stamps give dt after that.
    dt_s: float = 0.1
    max_linear_mps: float = 0.22
    max_angular_radps: float = 2.84
    #: heading priority: linear / priority_divisor while |heading error| > priority_angle_deg.
    priority_angle_deg: float = 30.0
    priority_divisor: float = 4.0
    #: |heading error| above which the robot turns on the spot (linear 0).
    turn_first_angle_deg: float = 90.0
    #: zero command within this distance (m) of the waypoint.
    reached_tolerance_m: float = 0.05
    #: carrot distance (m) ahead on the previous->current waypoint segment; 0 = aim at the
    #: waypoint.
    lookahead_m: float = 0.2
    #: the segment starts at the previous waypoint only if the robot is within this distance
    #: (m) of it when the waypoint changes; else at the robot.
    segment_join_m: float = 0.35
    #: distance loop on d * cos(heading error) (True) or on d as the seed (False).
    project_distance: bool = True
    #: zero command when odometry or plan is older than this (simulation time, s).
    watchdog_s: float = 0.5
    #: node: lockstep (answer each tick once) or realtime (answer each odom with latest plan).
    lockstep: bool = True
    #: the speed run's segment follower (motion profile).
    speed: ProfileConfig = ProfileConfig()

    def __post_init__(self) -> None:
        for name in ("dt_s", "max_linear_mps", "max_angular_radps", "priority_divisor",
                     "watchdog_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("reached_tolerance_m", "lookahead_m", "segment_join_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not 0 <= self.priority_angle_deg <= self.turn_first_angle_deg <= 180:
            raise ValueError("need 0 <= priority_angle_deg <= turn_first_angle_deg <= 180")


class ControlInputs(msgspec.Struct, frozen=True, kw_only=True):
    """What one step reads. ``stamp_ns``: the tick being answered (simulation time)."""

    stamp_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    odom_stamp_ns: int
    #: None before the first plan arrived.
    status: PlanStatus | None = None
    next_x_m: float = 0.0
    next_y_m: float = 0.0
    plan_stamp_ns: int = 0
    phase: str = ""
    from_x_m: float = 0.0
    from_y_m: float = 0.0

    @classmethod
    def from_messages(cls, stamp_ns: int, odom: Odometry, plan: Plan | None) -> ControlInputs:
        if plan is None:
            return cls(stamp_ns=stamp_ns, x_m=odom.x_m, y_m=odom.y_m, yaw_rad=odom.yaw_rad,
                       odom_stamp_ns=odom.stamp_ns)
        return cls(stamp_ns=stamp_ns, x_m=odom.x_m, y_m=odom.y_m, yaw_rad=odom.yaw_rad,
                   odom_stamp_ns=odom.stamp_ns, status=plan.status, next_x_m=plan.next_x_m,
                   next_y_m=plan.next_y_m, plan_stamp_ns=plan.stamp_ns, phase=plan.phase,
                   from_x_m=plan.from_x_m, from_y_m=plan.from_y_m)


class Command(msgspec.Struct, frozen=True, kw_only=True):
    """One step's output: the command, the errors it acted on and why (``mode``)."""

    linear_mps: float
    angular_radps: float
    distance_error_m: float = 0.0
    heading_error_rad: float = 0.0
    mode: Mode = "track"

    def to_message(self, stamp_ns: int) -> VelocityCommand:
        return VelocityCommand(stamp_ns=stamp_ns, linear_mps=self.linear_mps,
                               angular_radps=self.angular_radps,
                               distance_error_m=self.distance_error_m,
                               heading_error_rad=self.heading_error_rad)


def carrot_point(ax: float, ay: float, bx: float, by: float, px: float, py: float, *,
                 lookahead_m: float) -> tuple[float, float]:
    """The point ``lookahead_m`` beyond the projection of P on segment A->B, clamped to B."""
    sx, sy = bx - ax, by - ay
    length = math.hypot(sx, sy)
    if lookahead_m <= 0.0 or length < 1e-9:
        return bx, by
    ux, uy = sx / length, sy / length
    along = max(0.0, min(length, (px - ax) * ux + (py - ay) * uy))
    s = min(length, along + lookahead_m)
    return ax + ux * s, ay + uy * s


def cross_track_m(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    """Distance (m) from P to the segment A-B."""
    sx, sy = bx - ax, by - ay
    l2 = sx * sx + sy * sy
    t = 0.0 if l2 < 1e-18 else max(0.0, min(1.0, ((px - ax) * sx + (py - ay) * sy) / l2))
    return math.hypot(px - (ax + t * sx), py - (ay + t * sy))


class Controller:
    """Waypoint follower; feed it one :class:`ControlInputs` per tick, in stamp order."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = cfg = config or ControllerConfig()
        self.distance = PID(cfg.distance, limit=cfg.max_linear_mps)
        self.heading = PID(cfg.heading, limit=cfg.max_angular_radps, wrap=True)
        self._priority_rad = math.radians(cfg.priority_angle_deg)
        self._turn_rad = math.radians(cfg.turn_first_angle_deg)
        self._watchdog_ns = int(round(cfg.watchdog_s * NS_PER_S))
        self._last_stamp_ns: int | None = None
        self.waypoint: tuple[float, float] | None = None
        self.segment_start: tuple[float, float] | None = None
        self.mode: Mode = "no_plan"
        self.follower = SegmentFollower(cfg.speed, max_linear_mps=cfg.max_linear_mps,
                                        max_angular_radps=cfg.max_angular_radps)

    def reset(self) -> None:
        """Reset both loops (integral and previous error) and the segment follower."""
        self.distance.reset()
        self.heading.reset()
        self.follower.reset()

    def _stop(self, mode: Mode, d: float = 0.0, he: float = 0.0) -> Command:
        self.reset()
        self.mode = mode
        return Command(linear_mps=0.0, angular_radps=0.0, distance_error_m=d,
                       heading_error_rad=he, mode=mode)

    def _set_waypoint(self, wx: float, wy: float, px: float, py: float) -> None:
        if self.waypoint is not None and math.hypot(wx - self.waypoint[0],
                                                    wy - self.waypoint[1]) < 1e-6:
            return
        prev = self.waypoint
        join_m = self.config.segment_join_m
        if prev is not None and math.hypot(px - prev[0], py - prev[1]) <= join_m:
            self.segment_start = prev
        else:
            self.segment_start = (px, py)
        self.waypoint = (wx, wy)
        self.reset()

    def step(self, inp: ControlInputs) -> Command:
        """The command for tick ``inp.stamp_ns``."""
        cfg = self.config
        last = self._last_stamp_ns
        dt_s = cfg.dt_s if last is None else (inp.stamp_ns - last) / NS_PER_S
        if last is not None and inp.stamp_ns < last:
            # Time went backwards (a restarted simulator, a replay from the start): the
            # loops start again from this tick.
            self.reset()
            dt_s = cfg.dt_s
            self._last_stamp_ns = inp.stamp_ns
        elif last is None or inp.stamp_ns > last:
            self._last_stamp_ns = inp.stamp_ns
        if dt_s > cfg.watchdog_s:
            self.reset()  # a gap: the previous errors and integral are stale
        if inp.status is None:
            return self._stop("no_plan")
        if (inp.stamp_ns - inp.odom_stamp_ns > self._watchdog_ns
                or inp.stamp_ns - inp.plan_stamp_ns > self._watchdog_ns):
            return self._stop("watchdog")

        px, py, yaw = inp.x_m, inp.y_m, inp.yaw_rad
        wx, wy = inp.next_x_m, inp.next_y_m
        self._set_waypoint(wx, wy, px, py)
        d = math.hypot(wx - px, wy - py)
        he_wp = wrap_angle(math.atan2(wy - py, wx - px) - yaw) if d > 1e-9 else 0.0
        if inp.status == "reached":
            return self._stop("reached", d, he_wp)
        if inp.status == "no_path":
            return self._stop("no_path", d, he_wp)
        if inp.phase == "speed_run":
            v, w, fmode, left, fe = self.follower.step((inp.from_x_m, inp.from_y_m), (wx, wy),
                                                       (px, py, yaw), dt_s)
            self.mode = "hold" if fmode == "hold" else "turn" if fmode == "turn" else "track"
            return Command(linear_mps=saturate(v, cfg.max_linear_mps),
                           angular_radps=saturate(w, cfg.max_angular_radps),
                           distance_error_m=left, heading_error_rad=fe, mode=self.mode)
        self.follower.reset()
        if d < cfg.reached_tolerance_m:
            return self._stop("hold", d, he_wp)

        assert self.segment_start is not None
        ax, ay = self.segment_start
        cx, cy = carrot_point(ax, ay, wx, wy, px, py, lookahead_m=cfg.lookahead_m)
        he = wrap_angle(math.atan2(cy - py, cx - px) - yaw)
        turning = abs(he) > self._priority_rad
        e_lin = d * math.cos(he_wp) if cfg.project_distance else d
        linear = self.distance.update(e_lin, dt_s, integrate=not turning)
        angular = self.heading.update(he, dt_s)
        linear = max(0.0, linear)  # never reverse
        mode: Mode = "track"
        if abs(he) > self._turn_rad or abs(he_wp) > self._turn_rad:
            linear, mode = 0.0, "turn"
        elif turning:
            linear, mode = linear / cfg.priority_divisor, "priority"
        self.mode = mode
        return Command(linear_mps=saturate(linear, cfg.max_linear_mps),
                       angular_radps=saturate(angular, cfg.max_angular_radps),
                       distance_error_m=d, heading_error_rad=he, mode=mode)
