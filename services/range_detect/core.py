"""The range detector: LIDAR scans and poses in, a tri-state wall map out. No Zenoh here.

Each integrated scan gives observations per edge (+ wall, - open, 0 unseen), from
:mod:`.cell` (the seed's rule: the four sides of the cell whose centre the robot is near) or
:mod:`.lidar` (every edge the rays reach, plus the cell rule for the robot's own cell). The
observations are fused in a clamped score per edge: an edge becomes WALL when its score
reaches ``+decide_score``, OPEN at ``-decide_score``, and keeps its state in between, so a
decided edge flips only after repeated counter-evidence, never on one bad scan.

Repeated scans from one spot are not independent evidence, so a scan is integrated only
when the robot has moved (``lidar``: ``min_travel_m`` since the last integrated scan) or has
just arrived near a cell centre whose sides it has not yet seen on this visit. Turning in
place therefore never changes the map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np

from mazebot.common.errors import MazebotError
from mazebot.common.maze import Maze, edge_index
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell, LaserScan, Odometry, WallMap
from mazebot.common.sensing import SENSING_MODES, Sensing

from . import cell as cell_mode
from . import kernel
from . import lidar as lidar_mode
from .params import DetectorParams

Mode = Sensing
MODES: tuple[str, ...] = SENSING_MODES


class RejectedInput(MazebotError):
    """A scan or pose the detector refuses; ``reason`` is a short counter key."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


class RangeDetector:
    """A ``width`` x ``height`` wall map (cells ``cell_size_m`` wide) built from scans."""

    def __init__(self, width: int, height: int, cell_size_m: float, mode: str = "cell", *,
                 params: DetectorParams | None = None, start: Cell = (0, 0),
                 goals: Sequence[Cell] | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"sensing mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        self.params = params or DetectorParams()
        self.map = Maze.empty(width, height, start=start, goals=goals, cell_size_m=cell_size_m)
        self.version = 0
        self.integrated = 0
        self._score_h = np.zeros(self.map.h.shape)
        self._score_v = np.zeros(self.map.v.shape)
        self._last_xy: tuple[float, float] | None = None
        self._visit: Cell | None = None
        self._visit_seen: set[str] = set()
        #: The last map message and its version: a map that did not change is the same
        #: message again with the new stamp, not rebuilt from the grids every tick.
        self._wallmap: WallMap | None = None
        #: Ray numbers 0 .. n_rays - 1, for the rays' angles (a scan of another length is
        #: rejected before they are needed).
        self._ray_index = np.arange(self.params.n_rays)

    # ----- input checks ----------------------------------------------------------------------
    def check(self, scan: LaserScan, odom: Odometry) -> np.ndarray:
        """Raise :class:`RejectedInput` unless the scan and pose can be used; returns the
        ranges as an array."""
        n = len(scan.ranges_m)
        if n != self.params.n_rays:
            raise RejectedInput("scan_length",
                                f"scan has {n} rays, expected {self.params.n_rays}")
        ranges = np.asarray(scan.ranges_m, dtype=float)
        # The least and the greatest range say it all, in two calls: a NaN anywhere makes
        # both NaN, an infinity makes one of them infinite.
        least, most = float(ranges.min()), float(ranges.max())
        if not (math.isfinite(least) and math.isfinite(most)):
            raise RejectedInput("scan_nan", "scan has non-finite ranges")
        if least < 0.0:
            raise RejectedInput("negative_range", f"scan has negative ranges (min {least:.3f} m)")
        if not 0.0 <= scan.range_min_m < scan.range_max_m or scan.angle_increment_rad == 0.0:
            raise RejectedInput("scan_limits",
                                f"scan limits range_min {scan.range_min_m} m, range_max "
                                f"{scan.range_max_m} m, increment {scan.angle_increment_rad} "
                                f"rad are not usable")
        s = self.map.cell_size_m
        if not (0.0 <= odom.x_m <= self.map.width * s and 0.0 <= odom.y_m <= self.map.height * s
                and math.isfinite(odom.yaw_rad)):
            raise RejectedInput("pose_outside",
                                f"pose ({odom.x_m:.3f}, {odom.y_m:.3f}) m is outside the "
                                f"{self.map.width * s:g} x {self.map.height * s:g} m maze")
        return ranges

    # ----- update ----------------------------------------------------------------------------
    def update(self, scan: LaserScan, odom: Odometry) -> bool:
        """Integrate one scan taken at pose ``odom`` (map frame); True when the map changed.
        Raises :class:`RejectedInput` (map unchanged) on a bad scan or pose."""
        ranges = self.check(scan, odom)
        p = self.params
        x, y = odom.x_m, odom.y_m
        cell = self.map.cell_at(x, y)
        cx, cy = self.map.cell_center(cell)
        near_centre = math.hypot(x - cx, y - cy) <= p.sense_radius_m
        if not near_centre or cell != self._visit:
            self._visit, self._visit_seen = (cell if near_centre else None), set()
        sense_cell = near_centre and len(self._visit_seen) < 4
        moved = self._last_xy is None or math.hypot(
            x - self._last_xy[0], y - self._last_xy[1]) >= p.min_travel_m
        use_lidar = self.mode == "lidar" and moved
        if not (sense_cell or use_lidar):
            return False

        angles = odom.yaw_rad + scan.angle_min_rad + scan.angle_increment_rad * self._ray_index
        w, h, s = self.map.width, self.map.height, self.map.cell_size_m
        # The scan's limits and the grid: the same for the compiled and the NumPy paths.
        geometry = (scan.range_min_m, scan.range_max_m, w, h, s, p)
        k = kernel.kernels() if use_lidar and not sense_cell else None
        if k is not None:  # the usual scan, driving: observed and fused in one call
            changed = bool(k.observe_fuse(
                *lidar_mode.kernel_args(x, y, angles, ranges, *geometry), self._score_h,
                self._score_v, self.map.h, self.map.v, p.decide_score, p.max_score, WALL,
                OPEN))
        else:
            if use_lidar:
                lh, lv = lidar_mode.observe_scan(x, y, angles, ranges, *geometry)
                # C order both: the compiled fusion then has one layout to compile for.
                obs_h, obs_v = lh.astype(float, order="C"), lv.astype(float, order="C")
            else:
                obs_h = np.zeros(self.map.h.shape)
                obs_v = np.zeros(self.map.v.shape)
            if sense_cell:
                rays = lidar_mode.Rays.build(x, y, angles, ranges,
                                             range_min_m=scan.range_min_m,
                                             range_max_m=scan.range_max_m,
                                             free_tol_m=p.free_tol_m)
                sides = cell_mode.sense_sides(rays, cell, s, p)
                for d, o in sides.items():
                    if o == 0 or d in self._visit_seen:
                        continue
                    self._visit_seen.add(d)
                    grid, j, i = edge_index(cell, d)
                    target = obs_h if grid == "h" else obs_v
                    target[j, i] = o * p.decide_score  # decisive: the seed's own-cell rule
            changed = self._fuse(obs_h, obs_v)
        if use_lidar:
            self._last_xy = (x, y)
        self.integrated += 1
        if changed:
            self.version += 1
        return changed

    def _fuse(self, obs_h: np.ndarray, obs_v: np.ndarray) -> bool:
        """Add the observations to the clamped scores and decide the edges; True when one
        changed."""
        p = self.params
        # The compiled fusion where lidar sensing has loaded the kernels (cell sensing
        # integrates a scan only at cell centres: not worth importing a compiler for).
        k = kernel.kernels() if self.mode == "lidar" else None
        changed = False
        for score, obs, grid in ((self._score_h, obs_h, self.map.h),
                                 (self._score_v, obs_v, self.map.v)):
            if k is not None:
                changed = bool(k.fuse(score, obs, grid, p.decide_score, p.max_score, WALL,
                                      OPEN)) or changed
                continue
            # Ufuncs rather than np.clip, np.array_equal and masked assignment: the same
            # values, without those functions' Python-level overhead on every scan.
            np.add(score, obs, out=score)
            np.maximum(score, -p.max_score, out=score)
            np.minimum(score, p.max_score, out=score)
            new = np.where(score >= p.decide_score, WALL,
                           np.where(score <= -p.decide_score, OPEN, grid))
            if (new != grid).any():
                grid[...] = new
                changed = True
        return changed

    # ----- output ----------------------------------------------------------------------------
    def wallmap(self, stamp_ns: int) -> WallMap:
        """The current map as the ``obstacles`` message of tick ``stamp_ns``."""
        last = self._wallmap
        if last is not None and last.version == self.version:
            if last.stamp_ns != stamp_ns:
                last = self._wallmap = msgspec.structs.replace(last, stamp_ns=stamp_ns)
            return last
        self._wallmap = self.map.to_wallmap(stamp_ns=stamp_ns, version=self.version,
                                            sensing=self.mode)
        return self._wallmap

    def known(self) -> int:
        """Number of edges decided (not UNKNOWN)."""
        return self.map.known_count()

    def restore(self, msg: WallMap) -> None:
        """Adopt a previously published map (e.g. after a restart): its decided edges start
        at the deciding score."""
        self.map.update_from_wallmap(msg)
        self._wallmap = None  # the grids changed, the version may not have
        d = self.params.decide_score
        for score, grid in ((self._score_h, self.map.h), (self._score_v, self.map.v)):
            score[...] = np.where(grid == WALL, d, np.where(grid == OPEN, -d, 0.0))
        self.version = max(self.version, msg.version)


__all__ = ["MODES", "RangeDetector", "RejectedInput", "DetectorParams", "UNKNOWN"]
