"""Planner names -> classes (the ``--planner`` choices)."""

from __future__ import annotations

from mazebot.common.errors import ConfigError

from .astar import AStarPlanner
from .base import Planner
from .dstar import DStarLitePlanner
from .floodfill import FloodFillPlanner
from .seed import SeedPlanner

PLANNERS: dict[str, type[Planner]] = {
    "seed": SeedPlanner,
    "astar": AStarPlanner,
    "dstar": DStarLitePlanner,
    "floodfill": FloodFillPlanner,
}


def make_planner(name: str, *, diagonal: bool = False) -> Planner:
    """A fresh planner by name; raises ConfigError naming the known ones."""
    try:
        cls = PLANNERS[name]
    except KeyError:
        raise ConfigError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}") from None
    return cls(diagonal=diagonal)
