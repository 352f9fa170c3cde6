"""One PID loop, as in the seed's PID sums (docs/seed.md#pid-control), made correct.

- P on the error, I by the trapezoidal rule ``(e + e_prev) / 2 * dt``, D on the loop's **own**
  error ``(e - e_prev) / dt`` (the seed's heading loop used the linear derivative
  ``D_linear``: a bug not copied here).
- Anti-windup as the seed: the integral only grows while the P term is strictly inside the
  output limit; the caller may also hold integration (``integrate=False``).
- The output is saturated to ``[-limit, +limit]``.
- ``wrap=True`` for angles: the difference ``e - e_prev`` is wrapped to [-pi, pi] so an error
  crossing +-pi gives neither a derivative kick nor a wrong trapezoid.
- ``dt`` comes from message stamps (simulation time); ``dt <= 0`` (a repeated or out-of-order
  stamp) neither integrates nor differentiates: the last D term is held.
- After :meth:`reset` the first update has no previous error: D is 0 and nothing is
  integrated (no derivative kick on a new waypoint).
"""

from __future__ import annotations

import math

import msgspec


class PIDGains(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Gains of one loop (output units per error unit, per error unit-second, per error unit
    per second)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0


def wrap_angle(a_rad: float) -> float:
    """``a_rad`` wrapped to [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


def saturate(value: float, limit: float) -> float:
    """``value`` clamped to ``[-limit, limit]``."""
    return max(-limit, min(limit, value))


class PID:
    """A discrete PID loop with trapezoidal integral, P-term anti-windup and saturation."""

    def __init__(self, gains: PIDGains, *, limit: float, wrap: bool = False) -> None:
        if limit <= 0.0 or not math.isfinite(limit):
            raise ValueError(f"PID output limit must be finite and > 0, got {limit!r}")
        self.gains = gains
        self.limit = float(limit)
        self.wrap = wrap
        self.integral = 0.0
        self.prev_error: float | None = None
        self.p_term = 0.0
        self.i_term = 0.0
        self.d_term = 0.0
        self.output = 0.0

    def reset(self) -> None:
        """Forget the integral and the previous error (a new set point)."""
        self.integral = 0.0
        self.prev_error = None
        self.p_term = self.i_term = self.d_term = self.output = 0.0

    def update(self, error: float, dt_s: float, *, integrate: bool = True) -> float:
        """One step on ``error`` after ``dt_s`` seconds; returns the saturated output."""
        g = self.gains
        self.p_term = g.kp * error
        prev = self.prev_error
        if prev is not None and dt_s > 0.0:
            diff = wrap_angle(error - prev) if self.wrap else error - prev
            if integrate and -self.limit < self.p_term < self.limit:
                # Trapezoid over [prev, error]; with wrap, prev is taken on error's branch.
                self.integral += (2.0 * error - diff) / 2.0 * dt_s
            self.d_term = g.kd * diff / dt_s
        elif prev is None:
            self.d_term = 0.0
        if dt_s > 0.0 or prev is None:
            self.prev_error = error
        self.i_term = g.ki * self.integral
        self.output = saturate(self.p_term + self.i_term + self.d_term, self.limit)
        return self.output
