"""``lidar`` sensing: per-scan evidence for every edge the scan reaches.

For one scan (world-frame ray angles from the robot pose) and each edge of the grid:

- a **hit** is a return whose end point lies on the edge: within ``wall_thickness/2 +
  hit_tol`` of the edge's centre line and inside its span shrunk by ``end_margin`` at both
  ends (so the posts and the perpendicular walls at the corners never count for it);
- a **pass** is a ray whose free part (from ``range_min``, where the simulator starts its
  rays, up to ``range - free_tol``, or ``range_max`` for a ray with no return) crosses the
  edge's centre line inside the same shrunk span: had the wall been there, the ray would
  have stopped on its face, before the centre line.

Both are counted per edge with ``np.bincount`` over ray x grid-line arrays (no loop over
edges), so a 360-ray scan of a 16 x 16 maze costs well under a millisecond. A scan's
observation of an edge is WALL (+1) when enough rays hit it and (almost) none pass it, OPEN
(-1) for the converse, and none (0) when the scan did not see it or the rays disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import DetectorParams


@dataclass(frozen=True)
class Evidence:
    """Ray counts of one scan per edge: ``h_*`` shape (height + 1, width), ``v_*`` shape
    (height, width + 1), in the layout of :class:`common.maze.Maze`."""

    h_hits: np.ndarray
    h_pass: np.ndarray
    v_hits: np.ndarray
    v_pass: np.ndarray


@dataclass(frozen=True)
class Rays:
    """One scan's rays in the map frame: origin (m), world angles (rad), measured ranges (m),
    which rays returned a hit, and how far each ray is known free (m), from ``start_m``."""

    x_m: float
    y_m: float
    angles_rad: np.ndarray
    ranges_m: np.ndarray
    hit: np.ndarray
    free_m: np.ndarray
    #: Rays are sensed from this distance on (the simulator starts them there).
    start_m: float = 0.0

    @classmethod
    def build(cls, x_m: float, y_m: float, angles_rad: np.ndarray, ranges_m: np.ndarray, *,
              range_min_m: float, range_max_m: float, free_tol_m: float) -> Rays:
        hit = (ranges_m >= range_min_m) & (ranges_m <= range_max_m)
        no_return = ranges_m > range_max_m
        free = np.where(hit, ranges_m - free_tol_m,
                        np.where(no_return, range_max_m - free_tol_m, 0.0))
        return cls(x_m, y_m, angles_rad, ranges_m, hit, np.maximum(free, 0.0), range_min_m)


def evidence(rays: Rays, width: int, height: int, cell_size_m: float,
             p: DetectorParams) -> Evidence:
    """Hit and pass counts of every edge for one scan."""
    s = cell_size_m
    dx = np.cos(rays.angles_rad)
    dy = np.sin(rays.angles_rad)
    lo = p.end_margin_m / s
    hi = 1.0 - lo
    band = p.wall_thickness_m / 2.0 + p.hit_tol_m

    # Hits: end points of returning rays, indexed straight into the edge grids.
    r = rays.ranges_m[rays.hit]
    px = (rays.x_m + r * dx[rays.hit]) / s
    py = (rays.y_m + r * dy[rays.hit]) / s
    h_hits = _hits(px, py, along_n=width, line_n=height + 1, band=band / s, lo=lo, hi=hi)
    v_hits = _hits(py, px, along_n=height, line_n=width + 1, band=band / s, lo=lo, hi=hi).T

    # Passes: free parts of rays crossing each grid line (rays x lines).
    start = rays.start_m / s
    h_pass = _passes(rays.x_m / s, rays.y_m / s, dx, dy, start, rays.free_m / s,
                     along_n=width, line_n=height + 1, lo=lo, hi=hi)
    v_pass = _passes(rays.y_m / s, rays.x_m / s, dy, dx, start, rays.free_m / s,
                     along_n=height, line_n=width + 1, lo=lo, hi=hi).T
    return Evidence(h_hits, h_pass, v_hits, v_pass)


def _hits(along: np.ndarray, across: np.ndarray, *, along_n: int, line_n: int, band: float,
          lo: float, hi: float) -> np.ndarray:
    """Counts (line_n, along_n) of points (in cell units) near a grid line, inside an edge's
    shrunk span. ``across`` is the coordinate perpendicular to the lines."""
    line = np.rint(across)
    idx = np.floor(along)
    frac = along - idx
    ok = ((np.abs(across - line) <= band) & (line >= 0) & (line < line_n)
          & (idx >= 0) & (idx < along_n) & (frac >= lo) & (frac <= hi))
    flat = line[ok].astype(np.intp) * along_n + idx[ok].astype(np.intp)
    return np.bincount(flat, minlength=line_n * along_n).reshape(line_n, along_n)


def _passes(a0: float, c0: float, da: np.ndarray, dc: np.ndarray, start: float,
            free: np.ndarray, *,
            along_n: int, line_n: int, lo: float, hi: float) -> np.ndarray:
    """Counts (line_n, along_n) of rays whose free part (``start`` to ``free``) crosses the
    line ``c = k`` at an along-coordinate inside an edge's shrunk span (all in cell units)."""
    out = np.zeros((line_n, along_n), dtype=np.intp)
    # A ray's free part reaches at most its length across the lines: lines farther from the
    # sensor than the longest free part are never crossed, so they are left out of the
    # (rays x lines) arrays (in a 16 x 16 maze, half of them at the LDS-01's 3.5 m).
    reach = float(free.max(initial=0.0))
    k0 = max(0, math.floor(c0 - reach))
    k1 = min(line_n - 1, math.ceil(c0 + reach))
    if k1 < k0:
        return out
    lines = np.arange(k0, k1 + 1, dtype=float)
    # Rays (almost) parallel to the lines never cross one.
    crossing = np.abs(dc) > 1e-9
    d = (lines[None, :] - c0) / dc[crossing, None]
    a = a0 + d * da[crossing, None]
    idx = np.floor(a)
    frac = a - idx
    ok = ((d > start) & (d < free[crossing, None]) & (idx >= 0) & (idx < along_n)
          & (frac >= lo) & (frac <= hi))
    k = np.nonzero(ok)[1]
    flat = k * along_n + idx[ok].astype(np.intp)
    out[k0:k1 + 1] = np.bincount(flat, minlength=(k1 - k0 + 1) * along_n).reshape(
        k1 - k0 + 1, along_n)
    return out


def classify(hits: np.ndarray, passes: np.ndarray, p: DetectorParams) -> np.ndarray:
    """One scan's observation per edge: +1 wall, -1 open, 0 unseen or unclear (int8)."""
    wall = (hits >= p.min_rays) & (passes <= p.conflict_ratio * hits)
    open_ = (passes >= p.min_rays) & (hits <= p.conflict_ratio * passes)
    return wall.astype(np.int8) - open_.astype(np.int8)


def observe(rays: Rays, width: int, height: int, cell_size_m: float,
            p: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    """Observations (h, v) of every edge from one scan, see :func:`classify`."""
    ev = evidence(rays, width, height, cell_size_m, p)
    return classify(ev.h_hits, ev.h_pass, p), classify(ev.v_hits, ev.v_pass, p)
