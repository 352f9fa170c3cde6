"""Planner names -> classes (the ``--planner`` choices): the built-in planners plus every
planner another installed package registers in the entry-point group ``mazebot.planners``
(docs/planners.md).

A plugin's entry point is ``NAME = "package.module:Class"``; the class is a
:class:`~.base.Planner` subclass constructible as ``Class(diagonal=...)``. Plugins are loaded
once, when this module is first imported; one that fails to load or is not a planner is
skipped with a warning naming it, and a plugin cannot replace a built-in name.
"""

from __future__ import annotations

import logging
from importlib.metadata import EntryPoint, entry_points

from mazebot.common.errors import ConfigError

from .astar import AStarPlanner
from .base import Planner
from .dstar import DStarLitePlanner
from .floodfill import FloodFillPlanner
from .seed import SeedPlanner

log = logging.getLogger("mazebot.planner")

#: The entry-point group planner plugins register in.
ENTRY_POINT_GROUP = "mazebot.planners"

BUILTIN: dict[str, type[Planner]] = {
    "seed": SeedPlanner,
    "astar": AStarPlanner,
    "dstar": DStarLitePlanner,
    "floodfill": FloodFillPlanner,
}


def load_plugin(ep: EntryPoint) -> type[Planner] | None:
    """The planner class an entry point names, or None (logged) when it is not one."""
    try:
        cls = ep.load()
    except Exception as e:  # noqa: BLE001 - a broken plugin must not break mazebot
        log.warning("planner plugin %s (%s) failed to load: %s: %s", ep.name, ep.value,
                    type(e).__name__, e)
        return None
    if not (isinstance(cls, type) and issubclass(cls, Planner)):
        log.warning("planner plugin %s (%s) is not a Planner subclass; skipped", ep.name,
                    ep.value)
        return None
    return cls


def discover() -> dict[str, type[Planner]]:
    """The built-in planners plus the installed plugins, by name."""
    out = dict(BUILTIN)
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        if ep.name in out:
            log.warning("planner plugin %s (%s) shadows a planner of that name; skipped",
                        ep.name, ep.value)
            continue
        cls = load_plugin(ep)
        if cls is not None:
            out[ep.name] = cls
    return out


PLANNERS: dict[str, type[Planner]] = discover()


def planner_names() -> list[str]:
    """The ``--planner`` choices: built-ins first, then plugins in name order."""
    return list(PLANNERS)


def make_planner(name: str, *, diagonal: bool = False) -> Planner:
    """A fresh planner by name; raises ConfigError naming the known ones."""
    try:
        cls = PLANNERS[name]
    except KeyError:
        raise ConfigError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}") from None
    return cls(diagonal=diagonal)


def planner_distribution(name: str) -> tuple[str, str]:
    """The distribution that provides planner ``name`` and its version: ``mazebot`` for a
    built-in one, a plugin's own package otherwise (("", "") when it is unknown)."""
    from importlib.metadata import PackageNotFoundError, version

    if name in BUILTIN:
        try:
            return "mazebot", version("mazebot")
        except PackageNotFoundError:
            return "mazebot", ""
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name and ep.dist is not None:
            return ep.dist.name, ep.dist.version
    return "", ""
