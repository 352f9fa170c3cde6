"""Segment following with a motion profile: the speed run's controller.

In the competition task's speed run the planner hands the controller whole segments (from
``Plan.from_x_m, from_y_m`` to the waypoint), each a run of consecutive cells in one direction
(straight or diagonal) merged. The robot drives each one in two parts:

- **turn in place** to the segment's direction, angular velocity on a trapezoidal profile:
  ``w = min(w_max, sqrt(2 alpha |e|), |w_prev| + alpha dt, |e| / dt)`` with ``e`` the heading
  error, until ``|e| <= align_tol_rad``;
- **drive** along the segment, linear velocity on a trapezoidal profile over the distance
  left ``r``: ``v = min(v_max, sqrt(2 a r), v_prev + a dt, r / dt)`` (the last term: a
  command lasts one tick, so it never carries the robot past the end), steering with a P loop
  on the bearing of a point ``lookahead_m`` ahead on the segment. Heading off by more than
  ``realign_rad``: stop and turn in place again.

Limits: the TurtleBot3 Burger's 0.22 m/s and 2.84 rad/s (the controller's saturation), and
the acceleration limits of its navigation stack's local planner (ROBOTIS
``dwa_local_planner_params_burger.yaml``: ``acc_lim_x`` 2.5 m/s^2, ``acc_lim_theta``
3.2 rad/s^2), the defaults here (``[speed]`` in ``deploy/controller.toml``).
"""

from __future__ import annotations

import math

import msgspec

from .pid import saturate, wrap_angle


class ProfileConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``[speed]`` of ``deploy/controller.toml``."""

    max_linear_accel_mps2: float = 2.5
    max_angular_accel_radps2: float = 3.2
    #: steer to a point this far ahead on the segment (m).
    lookahead_m: float = 0.25
    #: angular velocity per radian of heading error while driving (1/s).
    heading_kp: float = 3.0
    #: the turn in place ends within this heading error (rad).
    align_tol_rad: float = 0.03
    #: stop and turn in place again beyond this heading error while driving (rad).
    realign_rad: float = 0.6
    #: the segment is done within this distance of its end (m).
    stop_tol_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("max_linear_accel_mps2", "max_angular_accel_radps2", "heading_kp",
                     "align_tol_rad", "realign_rad", "stop_tol_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"speed.{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.lookahead_m) and self.lookahead_m >= 0):
            raise ValueError(f"speed.lookahead_m must be finite and >= 0, got "
                             f"{self.lookahead_m!r}")


class SegmentFollower:
    """Follows one segment at a time; feed it one pose per tick."""

    def __init__(self, cfg: ProfileConfig, *, max_linear_mps: float,
                 max_angular_radps: float) -> None:
        self.cfg = cfg
        self.v_max = max_linear_mps
        self.w_max = max_angular_radps
        self.segment: tuple[float, float, float, float] | None = None
        self.aligned = False
        self.v = 0.0
        self.w = 0.0

    def reset(self) -> None:
        self.segment = None
        self.aligned = False
        self.v = self.w = 0.0

    def step(self, a: tuple[float, float], b: tuple[float, float],
             pose: tuple[float, float, float], dt_s: float
             ) -> tuple[float, float, str, float, float]:
        """``(linear, angular, mode, distance left, heading error)`` for this tick."""
        cfg = self.cfg
        dt = dt_s if dt_s > 0 else 0.1
        seg = (a[0], a[1], b[0], b[1])
        if seg != self.segment:
            self.segment = seg
            self.aligned = False
        px, py, yaw = pose
        sx, sy = b[0] - a[0], b[1] - a[1]
        length = math.hypot(sx, sy)
        d = math.hypot(b[0] - px, b[1] - py)
        if length < 1e-9:
            return self._out(0.0, 0.0, "hold", d, 0.0)
        ux, uy = sx / length, sy / length
        left = length - ((px - a[0]) * ux + (py - a[1]) * uy)
        if left <= cfg.stop_tol_m or d <= cfg.stop_tol_m:
            return self._out(0.0, 0.0, "hold", d, 0.0)
        if not self.aligned:
            e = wrap_angle(math.atan2(uy, ux) - yaw)
            if abs(e) > cfg.align_tol_rad:
                w = min(self.w_max, math.sqrt(2 * cfg.max_angular_accel_radps2 * abs(e)),
                        abs(self.w) + cfg.max_angular_accel_radps2 * dt, abs(e) / dt)
                return self._out(0.0, math.copysign(w, e), "turn", d, e)
            self.aligned = True
        s = max(0.0, min(length, length - left + cfg.lookahead_m))
        cx, cy = a[0] + ux * s, a[1] + uy * s
        e = wrap_angle(math.atan2(cy - py, cx - px) - yaw) if math.hypot(cx - px, cy - py) \
            > 1e-6 else 0.0
        if abs(e) > cfg.realign_rad:
            self.aligned = False
            return self._out(0.0, 0.0, "turn", d, e)
        v = min(self.v_max, math.sqrt(2 * cfg.max_linear_accel_mps2 * left),
                self.v + cfg.max_linear_accel_mps2 * dt, left / dt)
        w = saturate(cfg.heading_kp * e, self.w_max)
        return self._out(max(0.0, v), w, "track", d, e)

    def _out(self, v: float, w: float, mode: str, d: float, e: float
             ) -> tuple[float, float, str, float, float]:
        self.v, self.w = v, w
        return v, w, mode, d, e
