"""Tracking figures of a run, from its ``odom`` and ``planner`` messages (pure, no I/O).

Cross-track error: at each tick while the plan is ``exploring``, the distance from the robot
to the straight segment from the previous waypoint to the current one (both cell centres, as
the planner hands them over). Ticks before the first waypoint change have no segment and are
skipped. Time per cell: simulation time between successive changes of ``Plan.arrived``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import msgspec

from mazebot.common.messages import Odometry, Plan

from .core import NS_PER_S, cross_track_m


class CrossTrack(msgspec.Struct, frozen=True, kw_only=True):
    """Cross-track samples (m) and their stamps (ns)."""

    stamps_ns: list[int]
    errors_m: list[float]

    @property
    def mean_m(self) -> float:
        return sum(self.errors_m) / len(self.errors_m) if self.errors_m else 0.0

    @property
    def max_m(self) -> float:
        return max(self.errors_m, default=0.0)


def cross_track(odoms: Iterable[Odometry], plans: Iterable[Plan]) -> CrossTrack:
    """Cross-track error of each tick that has both an odometry and a plan (joined by stamp)."""
    by_stamp = {o.stamp_ns: o for o in odoms}
    stamps: list[int] = []
    errors: list[float] = []
    current: tuple[float, float] | None = None
    previous: tuple[float, float] | None = None
    for plan in sorted(plans, key=lambda p: p.stamp_ns):
        wp = (plan.next_x_m, plan.next_y_m)
        if current is None or math.hypot(wp[0] - current[0], wp[1] - current[1]) > 1e-6:
            previous, current = current, wp
        odom = by_stamp.get(plan.stamp_ns)
        if odom is None or previous is None or plan.status != "exploring":
            continue
        stamps.append(plan.stamp_ns)
        errors.append(cross_track_m(*previous, *current, odom.x_m, odom.y_m))
    return CrossTrack(stamps_ns=stamps, errors_m=errors)


def time_per_cell_s(plans: Sequence[Plan]) -> list[float]:
    """Seconds (simulation time) between successive changes of ``arrived``."""
    out: list[float] = []
    last_cell = None
    last_stamp = 0
    for plan in sorted(plans, key=lambda p: p.stamp_ns):
        if plan.arrived != last_cell:
            if last_cell is not None:
                out.append((plan.stamp_ns - last_stamp) / NS_PER_S)
            last_cell, last_stamp = plan.arrived, plan.stamp_ns
    return out
