"""``lidar`` sensing's per-scan work compiled with Numba: the edge counts and observations of
:mod:`.lidar` and the score fusion of :class:`.core.RangeDetector`, edge for edge the same.

At 360 rays the NumPy functions of :mod:`.lidar` are a few dozen calls on arrays of a few
thousand elements, so their cost is the calls' fixed overhead, not the arithmetic: about
0.3 ms a scan, as much as a fifth of the simulator's tick, for work that is a few thousand
multiplications. Here the same arithmetic runs ray by ray and line by line in machine code,
in a few tens of microseconds.

The NumPy functions stay the reference. The kernels do every floating-point operation in the
reference's order, on the same inputs (the rays' directions come from NumPy's own ``cos`` and
``sin``, whose last bit may differ from the C library's), with no fast-math (no reassociation,
no fused multiply-add), so they give the same counts bit for bit; ``tests/test_range_kernel.py``
holds them to that.

Numba is imported, and the kernels compiled (or loaded from Numba's on-disk cache), on the
first scan that needs them, so a detector in ``cell`` mode and every other service never pay
for it. Where Numba cannot be imported, or ``MAZEBOT_JIT=0`` is set, :func:`kernels` is None
and the NumPy reference runs instead, with the same results.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger("mazebot.range_detect")

#: ``MAZEBOT_JIT=0``: never compile, always run the NumPy reference.
JIT_ENV = "MAZEBOT_JIT"


def _counts(x_m: float, y_m: float, s: float, dx: np.ndarray, dy: np.ndarray,
            ranges: np.ndarray, range_min_m: float, range_max_m: float, free_tol_m: float,
            width: int, height: int, band_m: float, end_margin_m: float,
            out: np.ndarray) -> None:
    """Add one scan's hit counts then pass counts of every edge to ``out`` (length 2 n, the
    flat layout of :func:`.lidar._counts`): each ray's return and free length as
    :meth:`.lidar.Rays.build` has them (rays sensed from ``range_min_m`` on), the counts as
    :func:`.lidar._counts`, operation for operation."""
    n_h = (height + 1) * width
    n = n_h + (width + 1) * height
    lo = end_margin_m / s
    hi = 1.0 - lo
    band = band_m / s
    x0 = x_m / s
    y0 = y_m / s
    start = range_min_m / s
    rays = dx.shape[0]
    hit = np.empty(rays, dtype=np.bool_)
    free_s = np.empty(rays)
    reach = 0.0
    for r in range(rays):
        v = ranges[r]
        hit[r] = v >= range_min_m and v <= range_max_m
        if hit[r]:
            free = v - free_tol_m
        elif v > range_max_m:  # no return: free all the way
            free = range_max_m - free_tol_m
        else:
            free = 0.0
        free_s[r] = max(free, 0.0) / s
        if free_s[r] > reach:
            reach = free_s[r]
    for fam in range(2):
        if fam == 0:  # horizontal edges: lines y = k, along x
            a0, c0, along_n, line_n, offset = x0, y0, width, height + 1, 0
        else:  # vertical edges: lines x = k, along y
            a0, c0, along_n, line_n, offset = y0, x0, height, width + 1, n_h
        k0 = max(0, math.floor(c0 - reach))
        k1 = min(line_n - 1, math.ceil(c0 + reach))
        for r in range(rays):
            if fam == 0:
                da, dc = dx[r], dy[r]
            else:
                da, dc = dy[r], dx[r]
            if hit[r]:
                # The end point, as (sensor + range * direction) / cell size.
                ex = (x_m + ranges[r] * dx[r]) / s
                ey = (y_m + ranges[r] * dy[r]) / s
                along, across = (ex, ey) if fam == 0 else (ey, ex)
                line = np.rint(across)
                idx = math.floor(along)
                frac = along - idx
                if (abs(across - line) <= band and line >= 0 and line < line_n and idx >= 0
                        and idx < along_n and frac >= lo and frac <= hi):
                    out[offset + int(line) * along_n + idx] += 1
            if abs(dc) <= 1e-9:  # (almost) parallel to the lines: crosses none
                continue
            free = free_s[r]
            for k in range(k0, k1 + 1):
                d = (k - c0) / dc
                if d > start and d < free:
                    a = a0 + d * da
                    idx = math.floor(a)
                    frac = a - idx
                    if idx >= 0 and idx < along_n and frac >= lo and frac <= hi:
                        out[n + offset + k * along_n + idx] += 1


def _observe(x_m: float, y_m: float, s: float, dx: np.ndarray, dy: np.ndarray,
             ranges: np.ndarray, range_min_m: float, range_max_m: float, free_tol_m: float,
             width: int, height: int, band_m: float, end_margin_m: float, min_rays: int,
             conflict_ratio: float) -> np.ndarray:
    """One scan's observation of every edge, flat (the horizontal edges then the vertical
    ones): +1 wall, -1 open, 0 unseen or unclear, as :func:`.lidar.classify`."""
    n = (height + 1) * width + (width + 1) * height
    counts = np.zeros(2 * n, dtype=np.int64)
    _counts_jit(x_m, y_m, s, dx, dy, ranges, range_min_m, range_max_m, free_tol_m, width,
                height, band_m, end_margin_m, counts)
    obs = np.zeros(n, dtype=np.int8)
    for e in range(n):
        hits, passes = counts[e], counts[n + e]
        if hits >= min_rays and passes <= conflict_ratio * hits:
            obs[e] += 1
        if passes >= min_rays and hits <= conflict_ratio * passes:
            obs[e] -= 1
    return obs


def _fuse(score: np.ndarray, obs: np.ndarray, grid: np.ndarray, decide: float,
          max_score: float, wall: int, open_: int) -> bool:
    """Add ``obs`` to the clamped ``score`` and decide ``grid`` in place, as
    :meth:`.core.RangeDetector._fuse` does with ufuncs; True when an edge changed."""
    changed = False
    for j in range(score.shape[0]):
        for i in range(score.shape[1]):
            v = min(max(score[j, i] + obs[j, i], -max_score), max_score)
            score[j, i] = v
            old = grid[j, i]
            new = wall if v >= decide else (open_ if v <= -decide else old)
            if new != old:
                grid[j, i] = new
                changed = True
    return changed


def _observe_fuse(x_m: float, y_m: float, s: float, dx: np.ndarray, dy: np.ndarray,
                  ranges: np.ndarray, range_min_m: float, range_max_m: float,
                  free_tol_m: float, width: int, height: int, band_m: float,
                  end_margin_m: float, min_rays: int, conflict_ratio: float,
                  score_h: np.ndarray, score_v: np.ndarray, grid_h: np.ndarray,
                  grid_v: np.ndarray, decide: float, max_score: float, wall: int,
                  open_: int) -> bool:
    """:func:`_observe` then :func:`_fuse` of both grids, in one call: a scan with no cell
    rule to apply in between (the robot away from a cell centre, or its sides seen)."""
    obs = _observe_jit(x_m, y_m, s, dx, dy, ranges, range_min_m, range_max_m, free_tol_m,
                       width, height, band_m, end_margin_m, min_rays, conflict_ratio)
    n_h = (height + 1) * width
    obs_h = np.empty((height + 1, width))
    obs_v = np.empty((height, width + 1))
    for j in range(height + 1):
        for i in range(width):
            obs_h[j, i] = obs[j * width + i]
    for j in range(height):
        for i in range(width + 1):
            obs_v[j, i] = obs[n_h + i * height + j]  # the vertical edges go line by line
    changed = _fuse_jit(score_h, obs_h, grid_h, decide, max_score, wall, open_)
    return _fuse_jit(score_v, obs_v, grid_v, decide, max_score, wall, open_) or changed


# The compiled functions the compiled ones call (Numba resolves them when compiling).
_counts_jit: Any = _counts
_observe_jit: Any = _observe
_fuse_jit: Any = _fuse


@dataclass(frozen=True)
class Kernels:
    """The compiled functions (same signatures as the plain ones above)."""

    counts: Any
    observe: Any
    fuse: Any
    observe_fuse: Any


_kernels: Kernels | None = None
_tried = False
#: Detectors in several threads (a fleet on the in-memory bus) build the kernels once.
_lock = threading.Lock()


def kernels() -> Kernels | None:
    """The compiled kernels, built on the first call; None when they cannot be (Numba
    missing, or ``MAZEBOT_JIT=0``): the NumPy reference then runs instead."""
    global _kernels, _tried
    if _tried:
        return _kernels
    with _lock:
        if not _tried:
            _kernels = _load()
            _tried = True
    return _kernels


def _load() -> Kernels | None:
    if os.environ.get(JIT_ENV, "1").strip() == "0":
        log.info("%s=0: range detection runs its NumPy reference", JIT_ENV)
        return None
    try:
        import numba
    except ImportError as e:
        log.warning("numba cannot be imported (%s): range detection runs its NumPy "
                    "reference, several times slower", e)
        return None
    # The kernels keep the GIL (no ``nogil``): released, it hands the lockstep tick's
    # critical path to any other thread of the process, which then keeps it until it
    # blocks or for the interpreter's switch interval; in a run, a 25 microsecond kernel
    # took 145.
    try:
        return _build(numba.njit(cache=True))
    except RuntimeError as e:  # no folder to cache in (a read-only install, no home)
        log.warning("numba cannot cache the range-detection kernels (%s): they are compiled "
                    "in each process, a few seconds at its first lidar scan", e)
        return _build(numba.njit)


def _build(jit: Any) -> Kernels:
    global _counts_jit, _observe_jit, _fuse_jit
    _counts_jit, _observe_jit, _fuse_jit = jit(_counts), jit(_observe), jit(_fuse)
    return Kernels(counts=_counts_jit, observe=_observe_jit, fuse=_fuse_jit,
                   observe_fuse=jit(_observe_fuse))


def reset() -> None:
    """Forget the kernels, so that :func:`kernels` looks at ``MAZEBOT_JIT`` again (tests)."""
    global _kernels, _tried, _counts_jit, _observe_jit, _fuse_jit
    _kernels, _tried = None, False
    _counts_jit, _observe_jit, _fuse_jit = _counts, _observe, _fuse
