"""A fleet's Foxglove scene: every robot of one world in one 3D panel.

Each robot is a :class:`~.foxglove.FoxgloveScene` member (:class:`~.foxglove.FleetMember`):
its channels under its namespace (``bot1/foxglove/tf``, ``bot1/foxglove/scan``, ...), its
frames under it too (``map -> bot1/odom -> bot1/base_footprint -> bot1/base_link ->
bot1/base_scan``: one shared ``map``), its colour from :data:`~.foxglove.PALETTE` in the
order of the namespaces, its plan and the cells it holds.

The maze is drawn once, on ``fleet/foxglove/walls``: the true maze's walls coloured by the
**merged map** (:func:`merged_map`) of what every robot's ``obstacles`` knows, redrawn when
the merged map changes (before the true maze is known, the merged map's walls alone), with
the maze's start and goal tiles, stamped with the latest time any robot is at.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, UNKNOWN, WALL, MazeInfo

from .foxglove import PALETTE, Derived, FleetMember, FoxgloveScene, SceneConfig

#: The namespace of the channels shared by the robots (the maze).
FLEET_NAMESPACE = "fleet"


def merged_map(maps: Sequence[Maze]) -> Maze | None:
    """What the robots know together, per edge: a wall if one of them mapped a wall there,
    else open if one mapped it open, else unknown. So ``known`` is a wall a robot saw,
    ``missed`` one that none saw but some robot mapped open, ``phantom`` a wall a robot
    mapped where there is none. Maps of another size than the first are left out; None
    when there is no map."""
    if not maps:
        return None
    first = maps[0]
    same = [m for m in maps if (m.width, m.height) == (first.width, first.height)]
    out = first.copy()
    for name in ("h", "v"):
        edges = np.stack([getattr(m, name) for m in same])
        setattr(out, name, np.where((edges == WALL).any(axis=0), WALL,
                                    np.where((edges == OPEN).any(axis=0), OPEN,
                                             UNKNOWN)).astype(np.int8))
    return out


class FleetScene:
    """Every robot's scene and the shared maze (see the module docstring). ``namespaces``
    in the fleet's order: the first robot takes the first colour."""

    def __init__(self, namespaces: Sequence[str], cfg: SceneConfig | None = None) -> None:
        self.robots: dict[str, FoxgloveScene] = {
            ns: FoxgloveScene(cfg, member=FleetMember(ns, PALETTE[k % len(PALETTE)]))
            for k, ns in enumerate(namespaces)}
        #: Draws the walls: the true maze, and the merged map as its ``mapped``.
        self.maze = FoxgloveScene(cfg)
        self._drawn = self._versions()

    def _versions(self) -> dict[str, int | None]:
        return {ns: s.map_version for ns, s in self.robots.items()}

    def _stamp_ns(self) -> int:
        # The latest any robot is at: a robot behind the others would otherwise draw, at
        # its earlier time, walls the others found later.
        return max(s.last_stamp_ns for s in self.robots.values())

    def set_maze(self, info: MazeInfo) -> list[Derived]:
        """The true maze arrived: every robot's scene has it; the walls (on
        :data:`FLEET_NAMESPACE`'s channel)."""
        for s in self.robots.values():
            s.set_maze(info)
        self.maze.truth = Maze.from_info(info)
        return [self.maze.walls(self._stamp_ns())]

    def update_walls(self) -> list[Derived]:
        """The walls (on :data:`FLEET_NAMESPACE`'s channel) when the merged map changed
        (or the first map came); call it after each message given to a robot's scene. The
        map is merged again only when a robot's map version changed."""
        versions = self._versions()
        if versions == self._drawn:
            return []
        self._drawn = versions
        old = self.maze.mapped
        new = merged_map([s.mapped for s in self.robots.values() if s.mapped is not None])
        if new is None or (old is not None and np.array_equal(old.h, new.h)
                           and np.array_equal(old.v, new.v)):
            return []
        self.maze.mapped = new
        return [self.maze.walls(self._stamp_ns())]
