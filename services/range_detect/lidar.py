"""``lidar`` sensing: per-scan evidence for every edge the scan reaches.

For one scan (world-frame ray angles from the robot pose) and each edge of the grid:

- a **hit** is a return whose end point lies on the edge: within ``wall_thickness/2 +
  hit_tol`` of the edge's centre line and inside its span shrunk by ``end_margin`` at both
  ends (so the posts and the perpendicular walls at the corners never count for it);
- a **pass** is a ray whose free part (from ``range_min``, where the simulator starts its
  rays, up to ``range - free_tol``, or ``range_max`` for a ray with no return) crosses the
  edge's centre line inside the same shrunk span: had the wall been there, the ray would
  have stopped on its face, before the centre line.

Both are counted per edge with one ``np.bincount`` over ray x grid-line arrays (no loop over
edges), the horizontal and the vertical edges in the same array operations: at 360 rays a
scan is a few dozen NumPy calls on arrays of a few thousand elements, so each call's fixed
cost, not the arithmetic, is what a scan costs, and every call saved counts. A scan's
observation of an edge is WALL (+1) when enough rays hit it and (almost) none pass it, OPEN
(-1) for the converse, and none (0) when the scan did not see it or the rays disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel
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


@dataclass(frozen=True)
class _Families:
    """Families of grid lines ``c = k`` (k = 0 .. ``line_n`` - 1, cell units), each line cut
    into ``along_n`` edges along the other coordinate ``a``, seen from a sensor at (``a0``,
    ``c0``) with ray directions ``da``, ``dc`` (one row of rays per family). Edge (k, i) of
    family f is entry ``offset[f] + k * along_n[f] + i`` of the flat count vector."""

    a0: tuple[float, ...]
    c0: tuple[float, ...]
    along_n: tuple[int, ...]
    line_n: tuple[int, ...]
    offset: tuple[int, ...]
    da: np.ndarray
    dc: np.ndarray


def _counts(rays: Rays, width: int, height: int, cell_size_m: float,
            p: DetectorParams) -> np.ndarray:
    """Hit counts then pass counts of every edge for one scan, flat: the horizontal edges
    (lines y = j, along x; ``(height + 1) * width``) then the vertical ones (lines x = i,
    along y; ``(width + 1) * height``), each grid row-major by line."""
    s = cell_size_m
    dirs = np.array((np.cos(rays.angles_rad), np.sin(rays.angles_rad)))  # rows dx, dy
    lo = p.end_margin_m / s
    hi = 1.0 - lo
    band = p.wall_thickness_m / 2.0 + p.hit_tol_m
    n_h = (height + 1) * width
    n = n_h + (width + 1) * height
    x0, y0 = rays.x_m / s, rays.y_m / s
    # Horizontal edges run along x (dx) and their lines are crossed along y (dy); vertical
    # ones the other way round.
    lines = _Families(a0=(x0, y0), c0=(y0, x0), along_n=(width, height),
                      line_n=(height + 1, width + 1), offset=(0, n_h), da=dirs, dc=dirs[::-1])

    # Hits: end points of returning rays (x, y rows), indexed straight into the edge grids.
    r = rays.ranges_m[rays.hit]
    ends = (np.array(((rays.x_m,), (rays.y_m,))) + r * dirs[:, rays.hit]) / s
    hits = _hit_index(ends, lines, band=band / s, lo=lo, hi=hi)
    # Passes: free parts of rays crossing each grid line (lines x rays).
    passes = _pass_index(lines, rays.start_m / s, rays.free_m / s, lo=lo, hi=hi, base=n)
    return np.bincount(np.concatenate((hits, passes)), minlength=2 * n)


def evidence(rays: Rays, width: int, height: int, cell_size_m: float,
             p: DetectorParams) -> Evidence:
    """Hit and pass counts of every edge for one scan."""
    counts = _counts(rays, width, height, cell_size_m, p)
    n = (height + 1) * width + (width + 1) * height
    h_hits, v_hits = _grids(counts[:n], width, height)
    h_pass, v_pass = _grids(counts[n:], width, height)
    return Evidence(h_hits=h_hits, h_pass=h_pass, v_hits=v_hits, v_pass=v_pass)


def _hit_index(ends: np.ndarray, lines: _Families, *, band: float, lo: float, hi: float
               ) -> np.ndarray:
    """The edge index of each end point (x, y rows, cell units) near a grid line and inside
    an edge's shrunk span, every family's at once (for ``np.bincount``): family f takes its
    along-coordinate from row f of ``ends`` and the one across its lines from the other."""
    along, across = ends, ends[::-1]
    line = np.rint(across)
    idx = np.floor(along)
    frac = along - idx
    along_n = np.array(lines.along_n, dtype=float)[:, None]
    ok = ((np.abs(across - line) <= band) & (line >= 0)
          & (line < np.array(lines.line_n)[:, None]) & (idx >= 0) & (idx < along_n)
          & (frac >= lo) & (frac <= hi))
    return (np.array(lines.offset)[:, None] + line * along_n + idx)[ok].astype(np.intp)


def _pass_index(lines: _Families, start: float, free: np.ndarray, *, lo: float, hi: float,
                base: int = 0) -> np.ndarray:
    """The edge index (plus ``base``) of each (line, ray) pair whose ray's free part
    (``start`` to ``free``) crosses the line at an along-coordinate inside an edge's shrunk
    span, all in cell units; one entry per crossing, for ``np.bincount``.

    Every family's lines are the rows of one (lines x rays) array: lines are the rows
    because NumPy broadcasts a per-line value (a column) along a long row at full speed, a
    short row over many rows at a third of it. Only the distance along each ray to each
    line is computed for every pair; the pairs whose free part reaches the line (about one
    in ten in a maze) are picked out, and only they are tested against the edge spans. The
    arithmetic of each pair is that of a plain ray by ray, line by line count."""
    # A ray's free part reaches at most its length across the lines: lines farther from the
    # sensor than the longest free part are never crossed, so they are left out of the
    # arrays (in a 16 x 16 maze, half of them at the LDS-01's 3.5 m).
    reach = float(free.max(initial=0.0))
    spans = []
    for f, (sensor_c, line_n) in enumerate(zip(lines.c0, lines.line_n, strict=True)):
        k0 = max(0, math.floor(sensor_c - reach))
        k1 = min(line_n - 1, math.ceil(sensor_c + reach))
        if k1 >= k0:
            spans.append((f, k0, k1 - k0 + 1))
    if not spans:
        return np.empty(0, dtype=np.intp)
    family = np.repeat([f for f, _, _ in spans], [m for *_, m in spans])  # of each row
    k = np.concatenate([np.arange(k0, k0 + m, dtype=float) for _, k0, m in spans])
    c0, a0, along_n, offset = np.array(
        (lines.c0, lines.a0, lines.along_n, lines.offset), dtype=float)[:, family]
    dc = lines.dc[family]
    with np.errstate(divide="ignore", invalid="ignore"):  # dc == 0: masked below
        d = (k - c0)[:, None] / dc
        pair = np.flatnonzero((d > start) & (d < free))
    row, ray = np.divmod(pair, len(free))
    a = a0[row] + d.ravel()[pair] * lines.da[family[row], ray]
    idx = np.floor(a)
    frac = a - idx
    along_n = along_n[row]
    # Rays (almost) parallel to the lines never cross one (where the division made their d
    # inf or nan, the comparisons above were already false).
    ok = ((np.abs(dc.ravel()[pair]) > 1e-9) & (idx >= 0) & (idx < along_n)
          & (frac >= lo) & (frac <= hi))
    return (base + offset[row] + k[row] * along_n + idx)[ok].astype(np.intp)


def _passes(a0: float, c0: float, da: np.ndarray, dc: np.ndarray, start: float,
            free: np.ndarray, *,
            along_n: int, line_n: int, lo: float, hi: float) -> np.ndarray:
    """Counts (line_n, along_n) of rays whose free part (``start`` to ``free``) crosses the
    line ``c = k`` at an along-coordinate inside an edge's shrunk span (all in cell units):
    one family of lines through :func:`_pass_index`."""
    one = _Families(a0=(a0,), c0=(c0,), along_n=(along_n,), line_n=(line_n,), offset=(0,),
                    da=da[None], dc=dc[None])
    flat = _pass_index(one, start, free, lo=lo, hi=hi)
    return np.bincount(flat, minlength=line_n * along_n).reshape(line_n, along_n)


def classify(hits: np.ndarray, passes: np.ndarray, p: DetectorParams) -> np.ndarray:
    """One scan's observation per edge: +1 wall, -1 open, 0 unseen or unclear (int8)."""
    wall = (hits >= p.min_rays) & (passes <= p.conflict_ratio * hits)
    open_ = (passes >= p.min_rays) & (hits <= p.conflict_ratio * passes)
    return wall.astype(np.int8) - open_.astype(np.int8)


def observe(rays: Rays, width: int, height: int, cell_size_m: float,
            p: DetectorParams) -> tuple[np.ndarray, np.ndarray]:
    """Observations (h, v) of every edge from one scan, see :func:`classify`."""
    counts = _counts(rays, width, height, cell_size_m, p)
    n = (height + 1) * width + (width + 1) * height
    # Both grids classified at once, then cut apart (edge by edge the same as separately).
    return _grids(classify(counts[:n], counts[n:], p), width, height)


def _grids(flat: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The (h, v) grids of a flat per-edge array: the horizontal edges row by row, then the
    vertical ones line by line (the layout of :func:`_counts`)."""
    n_h = (height + 1) * width
    return flat[:n_h].reshape(height + 1, width), flat[n_h:].reshape(width + 1, height).T


def kernel_args(x_m: float, y_m: float, angles_rad: np.ndarray, ranges_m: np.ndarray,
                range_min_m: float, range_max_m: float, width: int, height: int,
                cell_size_m: float, p: DetectorParams) -> tuple[Any, ...]:
    """The arguments of one scan for :mod:`.kernel`'s ``observe`` (and the first of its
    ``observe_fuse``), typed as the kernels are compiled for."""
    return (float(x_m), float(y_m), float(cell_size_m), np.cos(angles_rad),
            np.sin(angles_rad), ranges_m, float(range_min_m), float(range_max_m),
            p.free_tol_m, width, height, p.wall_thickness_m / 2.0 + p.hit_tol_m,
            p.end_margin_m, p.min_rays, p.conflict_ratio)


def observe_scan(x_m: float, y_m: float, angles_rad: np.ndarray, ranges_m: np.ndarray,
                 range_min_m: float, range_max_m: float, width: int, height: int,
                 cell_size_m: float, p: DetectorParams, *, compiled: bool = True
                 ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`observe` of the scan's :class:`Rays`, by the compiled kernel
    (:mod:`.kernel`) when there is one and ``compiled``, else by the NumPy functions above,
    the reference, with the same result."""
    k = kernel.kernels() if compiled else None
    if k is None:
        rays = Rays.build(x_m, y_m, angles_rad, ranges_m, range_min_m=range_min_m,
                          range_max_m=range_max_m, free_tol_m=p.free_tol_m)
        return observe(rays, width, height, cell_size_m, p)
    return _grids(k.observe(*kernel_args(x_m, y_m, angles_rad, ranges_m, range_min_m,
                                         range_max_m, width, height, cell_size_m, p)),
                  width, height)
