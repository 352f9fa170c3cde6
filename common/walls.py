"""The maze's walls as axis-aligned boxes, and exact 2D ray casting against them.

One geometry serves the simulator and the synthetic LIDAR, so that what the range detector
is benchmarked and tested on is the wall shape the simulator builds: every run of collinear
WALL edges is one box centred on its grid line, ``thickness_m`` thick, and (by default)
extended by half the thickness at both ends so corners and T-junctions are closed like posts.
It needs numpy only (no pybullet), so the range detection bench can use it too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .maze import Maze
from .messages import WALL

#: An axis-aligned box in the map frame: (x_min, y_min, x_max, y_max), metres.
Box = tuple[float, float, float, float]
#: A wall segment on a grid line: (x0, y0, x1, y1), metres.
Segment = tuple[float, float, float, float]


def wall_runs(maze: Maze) -> list[Segment]:
    """Maximal straight runs of walls as segments (x0, y0, x1, y1), metres: consecutive
    wall edges on one grid line are merged (fewer boxes keep pybullet's mesh and the ray
    caster small)."""
    s = maze.cell_size_m
    runs: list[Segment] = [(a * s, j * s, b * s, j * s)
                           for j in range(maze.height + 1) for a, b in _runs(maze.h[j, :])]
    runs += [(i * s, a * s, i * s, b * s)
             for i in range(maze.width + 1) for a, b in _runs(maze.v[:, i])]
    return runs


def _runs(line: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges of consecutive walls along one grid line."""
    out = []
    i, n = 0, len(line)
    while i < n:
        if line[i] == WALL:
            k = i
            while k < n and line[k] == WALL:
                k += 1
            out.append((i, k))
            i = k
        else:
            i += 1
    return out


def wall_boxes(maze: Maze, thickness_m: float, *, extend_ends: bool = True) -> list[Box]:
    """The footprint of every wall box: runs widened to ``thickness_m`` and, with
    ``extend_ends``, extended by half of it at both ends."""
    h = thickness_m / 2.0
    e = h if extend_ends else 0.0
    boxes: list[Box] = []
    for x0, y0, x1, y1 in wall_runs(maze):
        if y0 == y1:  # along x
            boxes.append((min(x0, x1) - e, y0 - h, max(x0, x1) + e, y0 + h))
        else:
            boxes.append((x0 - h, min(y0, y1) - e, x0 + h, max(y0, y1) + e))
    return boxes


def cast_rays(boxes: Sequence[Box] | np.ndarray, x_m: float, y_m: float,
              angles_rad: np.ndarray, *, range_max_m: float, range_min_m: float = 0.0
              ) -> np.ndarray:
    """Exact ranges from (x, y) along map-frame ``angles_rad`` to the nearest box, ``inf``
    when there is no hit between ``range_min_m`` and ``range_max_m`` (slab method,
    vectorised over rays x boxes).

    Rays start at ``range_min_m``, as the simulator's pybullet rays do: a box the ray enters
    before it and leaves after it is hit at ``range_min_m``; a box wholly before it is not
    seen. A ray grazing a box's corner or running along its face hits it."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    # Only boxes within range_max of (x, y) on both axes can be hit.
    r = range_max_m
    b = b[(b[:, 2] >= x_m - r) & (b[:, 0] <= x_m + r)
          & (b[:, 3] >= y_m - r) & (b[:, 1] <= y_m + r)]
    angles_rad = np.asarray(angles_rad, dtype=float)
    if len(b) == 0:
        return np.full(angles_rad.shape, np.inf)
    dx = np.cos(angles_rad)[:, None]
    dy = np.sin(angles_rad)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        tx0 = (b[None, :, 0] - x_m) / dx
        tx1 = (b[None, :, 2] - x_m) / dx
        ty0 = (b[None, :, 1] - y_m) / dy
        ty1 = (b[None, :, 3] - y_m) / dy
    # A ray parallel to a slab is inside it for all t or never.
    inside_x = (b[None, :, 0] <= x_m) & (x_m <= b[None, :, 2])
    inside_y = (b[None, :, 1] <= y_m) & (y_m <= b[None, :, 3])
    tx_lo = np.where(dx == 0, np.where(inside_x, -np.inf, np.inf), np.minimum(tx0, tx1))
    tx_hi = np.where(dx == 0, np.where(inside_x, np.inf, -np.inf), np.maximum(tx0, tx1))
    ty_lo = np.where(dy == 0, np.where(inside_y, -np.inf, np.inf), np.minimum(ty0, ty1))
    ty_hi = np.where(dy == 0, np.where(inside_y, np.inf, -np.inf), np.maximum(ty0, ty1))
    t_in = np.maximum(tx_lo, ty_lo)
    t_out = np.minimum(tx_hi, ty_hi)
    t_hit = np.where(t_in >= range_min_m, t_in,
                     np.where(t_out >= range_min_m, range_min_m, np.inf))
    t_hit = np.where(t_in <= t_out + 1e-9, t_hit, np.inf)
    best = t_hit.min(axis=1)
    return np.where(best <= range_max_m, best, np.inf)
