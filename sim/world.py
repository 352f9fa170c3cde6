"""The maze world in pybullet: a floor plane and every wall in ONE static triangle mesh.

One static body per wall steps ~9x slower, and ``createCollisionShapeArray`` silently keeps
only 16 shapes, so walls are merged: collinear runs of wall edges become one box each
(:func:`mazebot.common.walls.wall_boxes`, the geometry the synthetic LIDAR casts against too)
and all boxes go into a single concave (BVH) triangle mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import pybullet as pb

from mazebot.common.maze import Maze
from mazebot.common.walls import Box, wall_boxes

# The 12 triangles of a box, outward faces, over the vertex numbering of _box_vertices.
_BOX_FACES = (
    (0, 2, 1), (0, 3, 2),  # bottom
    (4, 5, 6), (4, 6, 7),  # top
    (0, 1, 5), (0, 5, 4),  # south
    (1, 2, 6), (1, 6, 5),  # east
    (2, 3, 7), (2, 7, 6),  # north
    (3, 0, 4), (3, 4, 7),  # west
)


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
    walls_id = walls_body(client, maze, boxes, height_m)
    pb.changeDynamics(walls_id, -1, lateralFriction=0.5, physicsClientId=client)
    # The LIDAR's rays test only ``wall_group``; the floor (an infinite plane every ray
    # would otherwise test) is in a group of its own. Both still collide with the robot.
    pb.setCollisionFilterGroupMask(walls_id, -1, wall_group, 0xFFFF, physicsClientId=client)
    pb.setCollisionFilterGroupMask(floor_id, -1, floor_group, 0xFFFF, physicsClientId=client)
    return World(floor_id, walls_id, tuple(boxes))


def walls_body(client: int, maze: Maze, boxes: list[Box], height_m: float) -> int:
    """The static body of all walls, one concave triangle mesh, in ``client``."""
    if not boxes:
        raise ValueError(f"maze {maze.name!r} has no walls")
    vertices, indices = wall_mesh(boxes, height_m)
    wall_shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices, indices=indices,
                                         flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
                                         physicsClientId=client)
    if wall_shape < 0:
        raise RuntimeError(f"pybullet refused the wall mesh ({len(vertices)} vertices)")
    return int(pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=wall_shape,
                                  physicsClientId=client))


def build_ray_world(client: int, world: World, maze: Maze, *, height_m: float,
                    wall_group: int = 1) -> int:
    """The same walls, alone in a second client the LIDAR casts in: every ray would
    otherwise also be tested against the robot it starts inside (pybullet applies the
    collision mask only after that test), which took a third of a 360-ray scan. What a ray
    can hit is the walls, static: nothing in the physics world moves them. Returns their
    body id there (in ``wall_group``: a static body's default group is one no ray tests).
    The boxes are ``world``'s, the physics world's."""
    walls_id = walls_body(client, maze, list(world.boxes), height_m)
    pb.setCollisionFilterGroupMask(walls_id, -1, wall_group, 0xFFFF, physicsClientId=client)
    return walls_id

