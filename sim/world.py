"""The maze world in pybullet: a floor plane and every wall in ONE static triangle mesh.

One static body per wall steps ~9x slower, and ``createCollisionShapeArray`` silently keeps
only 16 shapes (DESIGN.md), so walls are merged: collinear runs of wall edges become one box
each and all boxes go into a single concave (BVH) triangle mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
from mazebot.common.maze import Maze
from mazebot.common.messages import WALL

#: An axis-aligned box in the map frame: (x_min, y_min, x_max, y_max), metres.
Box = tuple[float, float, float, float]

# The 12 triangles of a box, outward faces, over the vertex numbering of _box_vertices.
_BOX_FACES = (
    (0, 2, 1), (0, 3, 2),  # bottom
    (4, 5, 6), (4, 6, 7),  # top
    (0, 1, 5), (0, 5, 4),  # south
    (1, 2, 6), (1, 6, 5),  # east
    (2, 3, 7), (2, 7, 6),  # north
    (3, 0, 4), (3, 4, 7),  # west
)


def wall_runs(maze: Maze) -> list[tuple[float, float, float, float]]:
    """Maximal straight runs of walls as segments (x0, y0, x1, y1), metres: consecutive
    wall edges on one grid line are merged."""
    s = maze.cell_size_m
    runs: list[tuple[float, float, float, float]] = []
    for j in range(maze.height + 1):
        i = 0
        while i < maze.width:
            if maze.h[j, i] == WALL:
                k = i
                while k < maze.width and maze.h[j, k] == WALL:
                    k += 1
                runs.append((i * s, j * s, k * s, j * s))
                i = k
            else:
                i += 1
    for i in range(maze.width + 1):
        j = 0
        while j < maze.height:
            if maze.v[j, i] == WALL:
                k = j
                while k < maze.height and maze.v[k, i] == WALL:
                    k += 1
                runs.append((i * s, j * s, i * s, k * s))
                j = k
            else:
                j += 1
    return runs


def wall_boxes(maze: Maze, thickness_m: float) -> list[Box]:
    """The footprint of every wall box: runs widened to ``thickness_m`` and extended by half
    of it at both ends (so corners and T-junctions are closed)."""
    h = thickness_m / 2.0
    return [(min(x0, x1) - h, min(y0, y1) - h, max(x0, x1) + h, max(y0, y1) + h)
            for x0, y0, x1, y1 in wall_runs(maze)]


def _box_vertices(b: Box, height_m: float) -> list[tuple[float, float, float]]:
    x0, y0, x1, y1 = b
    return [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0),
            (x0, y0, height_m), (x1, y0, height_m), (x1, y1, height_m), (x0, y1, height_m)]


def wall_mesh(boxes: list[Box], height_m: float) -> tuple[list[tuple[float, float, float]],
                                                          list[int]]:
    """Vertices and triangle indices of all boxes as one mesh."""
    vertices: list[tuple[float, float, float]] = []
    indices: list[int] = []
    for b in boxes:
        base = len(vertices)
        vertices.extend(_box_vertices(b, height_m))
        for tri in _BOX_FACES:
            indices.extend(base + k for k in tri)
    return vertices, indices


@dataclass(frozen=True)
class World:
    """Body ids of the built world."""

    floor_id: int
    walls_id: int
    boxes: tuple[Box, ...]


def build_world(client: int, maze: Maze, *, thickness_m: float, height_m: float,
                wall_group: int = 1, floor_group: int = 4) -> World:
    """Create the floor and the walls body in the pybullet client ``client``."""
    floor_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    floor_id = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=floor_shape,
                                  physicsClientId=client)
    pb.changeDynamics(floor_id, -1, lateralFriction=1.0, physicsClientId=client)
    boxes = wall_boxes(maze, thickness_m)
    if not boxes:
        raise ValueError(f"maze {maze.name!r} has no walls")
    vertices, indices = wall_mesh(boxes, height_m)
    wall_shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices, indices=indices,
                                         flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
                                         physicsClientId=client)
    if wall_shape < 0:
        raise RuntimeError(f"pybullet refused the wall mesh ({len(vertices)} vertices)")
    walls_id = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=wall_shape,
                                  physicsClientId=client)
    pb.changeDynamics(walls_id, -1, lateralFriction=0.5, physicsClientId=client)
    # The LIDAR's rays test only ``wall_group``; the floor (an infinite plane every ray
    # would otherwise test) is in a group of its own. Both still collide with the robot.
    pb.setCollisionFilterGroupMask(walls_id, -1, wall_group, 0xFFFF, physicsClientId=client)
    pb.setCollisionFilterGroupMask(floor_id, -1, floor_group, 0xFFFF, physicsClientId=client)
    return World(floor_id, walls_id, tuple(boxes))


def cast_rays_2d(boxes: list[Box] | tuple[Box, ...], x_m: float, y_m: float,
                 angles_rad: np.ndarray, *, range_min_m: float, range_max_m: float
                 ) -> np.ndarray:
    """Exact ranges from (x, y) along map-frame ``angles_rad`` to the nearest box footprint,
    counting only hits between ``range_min_m`` and ``range_max_m`` (``inf`` otherwise).
    A geometric reference for the LIDAR, independent of pybullet (slab method)."""
    dx = np.cos(angles_rad)[:, None]
    dy = np.sin(angles_rad)[:, None]
    b = np.asarray(boxes, dtype=float)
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
    # Rays start at range_min: a box entered before it but left after it is hit at range_min.
    t_hit = np.where(t_in >= range_min_m, t_in, np.where(t_out >= range_min_m, range_min_m,
                                                          np.inf))
    t_hit = np.where(t_in <= t_out, t_hit, np.inf)
    best = t_hit.min(axis=1)
    return np.where(best <= range_max_m, best, np.inf)
