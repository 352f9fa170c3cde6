"""A kinematic unicycle: the robot model the controller's tests drive (no physics, no Zenoh;
only tests use it, so it lives here rather than in the product).

State: pose (x, y, yaw) in the map frame and the body-frame velocity actually applied. A
command is held for one step ``dt_s`` and integrated exactly along the arc. Optional limits
make it less ideal than a pure integrator: maximum wheel-level accelerations
(``max_linear_accel_mps2``, ``max_angular_accel_radps2``; 0 = unlimited) approximate the
motors' response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class Unicycle:
    """Pose and applied velocity of a kinematic unicycle (SI units, REP-103)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    v_mps: float = 0.0
    w_radps: float = 0.0
    max_linear_accel_mps2: float = 0.0
    max_angular_accel_radps2: float = 0.0

    @staticmethod
    def _ramp(current: float, target: float, max_accel: float, dt_s: float) -> float:
        if max_accel <= 0.0:
            return target
        step = max_accel * dt_s
        return current + max(-step, min(step, target - current))

    def step(self, linear_mps: float, angular_radps: float, dt_s: float) -> None:
        """Apply a command for ``dt_s`` seconds."""
        self.v_mps = self._ramp(self.v_mps, linear_mps, self.max_linear_accel_mps2, dt_s)
        self.w_radps = self._ramp(self.w_radps, angular_radps, self.max_angular_accel_radps2,
                                  dt_s)
        v, w, th = self.v_mps, self.w_radps, self.yaw_rad
        if abs(w) < 1e-9:
            self.x_m += v * math.cos(th) * dt_s
            self.y_m += v * math.sin(th) * dt_s
        else:
            th2 = th + w * dt_s
            self.x_m += v / w * (math.sin(th2) - math.sin(th))
            self.y_m += -v / w * (math.cos(th2) - math.cos(th))
        self.yaw_rad = math.atan2(math.sin(th + w * dt_s), math.cos(th + w * dt_s))
