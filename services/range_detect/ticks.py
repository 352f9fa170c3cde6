"""The range detector's side of the lockstep protocol, without Zenoh.

Tick k: the simulator publishes ``scan`` k (on scan ticks) then ``odom`` k. Each ``odom`` is
answered with one ``obstacles`` WallMap stamped k, built after integrating the scan stamped k
if it came. A scan that arrives after its odometry is integrated on arrival (its answer goes
out with the next tick). A re-sent odom (the simulator repeating a tick nobody finished) gets
the cached answer again, and a re-sent scan is not integrated twice. Bad input is rejected,
counted by reason and logged; the map is unchanged and the tick is still answered.
"""

from __future__ import annotations

import logging
from collections import Counter, OrderedDict
from typing import Any

from mazebot.common.lockstep import TickJoiner
from mazebot.common.messages import LaserScan, Odometry, WallMap, encode

from .core import RangeDetector, RejectedInput

log = logging.getLogger("mazebot.range_detect")


class RangeTicks:
    """Pairs scans with poses by stamp and answers each odom tick."""

    def __init__(self, detector: RangeDetector, *, lockstep: bool = True, keep: int = 16) -> None:
        self.detector = detector
        self.keep = keep
        self.joiner = TickJoiner(["odom"], lockstep=lockstep, trigger="odom", keep=keep)
        self.rejected: Counter[str] = Counter()
        self.latest: WallMap | None = None
        self.late = 0
        self._scans: OrderedDict[int, LaserScan] = OrderedDict()
        self._poses: OrderedDict[int, Odometry] = OrderedDict()
        self._done: OrderedDict[int, None] = OrderedDict()

    def on_scan(self, scan: LaserScan) -> None:
        stamp = scan.stamp_ns
        if stamp in self._done:
            return
        pose = self._poses.get(stamp)
        if pose is not None:
            self.late += 1
            log.info("range_detect: scan stamped %d came after its odometry (%d so far)",
                     stamp, self.late)
            self._integrate(scan, pose)
            return
        self._scans[stamp] = scan
        _trim(self._scans, self.keep)

    def on_odom(self, odom: Odometry) -> bytes | None:
        """The encoded ``obstacles`` answer of this odom tick (None: nothing to send)."""
        ready = self.joiner.add("odom", odom)
        if ready is None:
            return None
        if ready.repeat:
            return bytes(self.joiner.cached(ready.stamp_ns))
        stamp = ready.stamp_ns
        self._poses[stamp] = odom  # for a scan of this tick that comes late (or again)
        _trim(self._poses, self.keep)
        scan = self._scans.pop(stamp, None)
        if scan is not None:
            self._integrate(scan, odom)
        msg = self.detector.wallmap(stamp)
        data = encode(msg)
        self.joiner.answered(stamp, data)
        self.latest = msg
        return data

    def _integrate(self, scan: LaserScan, odom: Odometry) -> None:
        try:
            self.detector.update(scan, odom)
        except RejectedInput as e:
            self.rejected[e.reason] += 1
            log.warning("range_detect: rejected scan/pose stamped %d (%s, %d so far): %s",
                        scan.stamp_ns, e.reason, self.rejected[e.reason], e)
            return
        self._done[scan.stamp_ns] = None  # a re-sent copy is not integrated twice
        _trim(self._done, self.keep)


def _trim(d: OrderedDict[int, Any], keep: int) -> None:
    while len(d) > keep:
        d.popitem(last=False)
