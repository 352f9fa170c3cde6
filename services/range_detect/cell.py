"""``cell`` sensing (the seed's rule): the four walls of the cell the robot is in.

With the robot near the centre of cell (i, j), each side's edge is at about half a cell
(minus half the wall thickness for the wall's face). The rays within ``cell_window_deg`` of a
side's outward normal vote: a return whose projection on the normal ends before the edge's
centre line plus ``hit_tol`` says wall, a ray that runs further (or has no return) says open.
A side is decided when enough rays agree; otherwise it stays unobserved for this scan.
"""

from __future__ import annotations

import math

import numpy as np

from mazebot.common.grid import DIRECTION_ORDER, DIRECTIONS
from mazebot.common.messages import Cell

from .lidar import Rays
from .params import DetectorParams

#: Outward normal angle of each side, radians (E 0, N pi/2, W pi, S -pi/2).
NORMALS: dict[str, float] = {d: math.atan2(dy, dx) for d, (dx, dy) in DIRECTIONS.items()}


def edge_distance_m(x_m: float, y_m: float, cell: Cell, direction: str,
                    cell_size_m: float) -> float:
    """Distance from (x, y) to the centre line of ``cell``'s ``direction`` edge, metres,
    measured along the side's outward normal: the edge lies on the far side of the cell in
    the direction's step (x = (i + 1) s going east, x = i s going west, and so on)."""
    (i, j), (dx, dy) = cell, DIRECTIONS[direction]
    s = cell_size_m
    return dx * ((i + (dx > 0)) * s - x_m) + dy * ((j + (dy > 0)) * s - y_m)


def sense_sides(rays: Rays, cell: Cell, cell_size_m: float, p: DetectorParams
                ) -> dict[str, int]:
    """Observation of each side of ``cell`` from one scan: +1 wall, -1 open, 0 unclear."""
    window = math.radians(p.cell_window_deg)
    usable = rays.hit | (rays.free_m > 0.0)
    out: dict[str, int] = {}
    for d in DIRECTION_ORDER:
        off = np.remainder(rays.angles_rad - NORMALS[d] + math.pi, 2 * math.pi) - math.pi
        sel = usable & (np.abs(off) <= window)
        proj = np.where(rays.hit, rays.ranges_m, np.inf) * np.cos(off)
        limit = edge_distance_m(rays.x_m, rays.y_m, cell, d, cell_size_m) + p.hit_tol_m
        walls = int(np.count_nonzero(sel & (proj <= limit)))
        opens = int(np.count_nonzero(sel & (proj > limit)))
        if walls >= p.min_rays and opens <= p.conflict_ratio * walls:
            out[d] = 1
        elif opens >= p.min_rays and walls <= p.conflict_ratio * opens:
            out[d] = -1
        else:
            out[d] = 0
    return out
