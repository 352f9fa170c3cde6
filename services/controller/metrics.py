"""Tracking figures of a run, from its ``odom`` and ``planner`` messages (pure, no I/O).

Cross-track error: at each tick while the plan is ``exploring``, the distance from the robot
to the segment it is driving: from the centre of the cell it departed (``Plan.arrived``) to
the plan's waypoint. A replan that changes the waypoint mid-move changes the segment's end,
never its start (measured against the previous waypoint instead, one replan read as the
robot being a cell off its track). Ticks at the departed cell's centre itself (waypoint
there) are skipped. Time per cell: simulation time between successive changes of ``Plan.arrived``.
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


def driven_segment(plan: Plan, *, cell_size_m: float = 1.0
                   ) -> tuple[float, float, float, float] | None:
    """``(x0, y0, x1, y1)``: from the centre of the cell the robot departed to the plan's
    waypoint (m, map frame); None when the waypoint is that centre (no segment)."""
    x0, y0 = ((plan.arrived[0] + 0.5) * cell_size_m, (plan.arrived[1] + 0.5) * cell_size_m)
    if math.hypot(plan.next_x_m - x0, plan.next_y_m - y0) <= 1e-6:
        return None
    return x0, y0, plan.next_x_m, plan.next_y_m


def cross_track(odoms: Iterable[Odometry], plans: Iterable[Plan], *,
                cell_size_m: float = 1.0) -> CrossTrack:
    """Cross-track error of each tick that has both an odometry and a plan (joined by stamp)."""
    by_stamp = {o.stamp_ns: o for o in odoms}
    stamps: list[int] = []
    errors: list[float] = []
    for plan in sorted(plans, key=lambda p: p.stamp_ns):
        odom = by_stamp.get(plan.stamp_ns)
        segment = driven_segment(plan, cell_size_m=cell_size_m)
        if odom is None or segment is None or plan.status != "exploring":
            continue
        stamps.append(plan.stamp_ns)
        errors.append(cross_track_m(*segment, odom.x_m, odom.y_m))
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
