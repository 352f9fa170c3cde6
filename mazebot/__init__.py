"""mazebot: a ROS-free maze-robot stack, as a library.

Run the whole stack on a maze (:func:`run`), explore it on the grid (:func:`explore`), load
or generate mazes, write a planner (:class:`Planner`), read a recording
(:func:`read_recording`), sweep planners over many mazes (:func:`sweep`). Every result is
a typed struct, every error a :class:`MazebotError`. docs/api.md has the whole surface,
with examples.

The names are imported on first use, so ``import mazebot`` is cheap (each service process
imports the package).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from mazebot.api import (
        Message,
        explore,
        explore_fleet,
        generate_maze,
        load_maze,
        planners,
        read_recording,
        run,
        run_fleet,
        shipped_mazes,
        sweep,
    )
    from mazebot.common.errors import BagError, ConfigError, MazebotError, MazeFormatError
    from mazebot.common.maze import Maze
    from mazebot.common.sensing import SENSING_MODES, Sensing
    from mazebot.services.launch.config import StackConfig
    from mazebot.services.launch.fleetresult import FleetRunResult, RobotRun
    from mazebot.services.launch.result import RunFailed, RunResult, read_summary
    from mazebot.services.launch.supervise import LaunchError
    from mazebot.services.planner.base import Planner
    from mazebot.services.planner.explore import ExploreResult, PlannerFailed
    from mazebot.services.planner.fleet import FleetResult
    from mazebot.sweeps.engine import SweepResult
    from mazebot.sweeps.runner import Row

#: public name -> the module that defines it
_WHERE = {
    **dict.fromkeys(("run", "explore", "load_maze", "generate_maze", "planners",
                     "shipped_mazes", "read_recording", "Message", "sweep",
                     "explore_fleet", "run_fleet"), "mazebot.api"),
    **dict.fromkeys(("MazebotError", "MazeFormatError", "ConfigError", "BagError"),
                    "mazebot.common.errors"),
    "Maze": "mazebot.common.maze",
    "Sensing": "mazebot.common.sensing",
    "SENSING_MODES": "mazebot.common.sensing",
    "StackConfig": "mazebot.services.launch.config",
    **dict.fromkeys(("RunResult", "RunFailed", "read_summary"),
                    "mazebot.services.launch.result"),
    "Planner": "mazebot.services.planner.base",
    "LaunchError": "mazebot.services.launch.supervise",
    **dict.fromkeys(("ExploreResult", "PlannerFailed"), "mazebot.services.planner.explore"),
    "SweepResult": "mazebot.sweeps.engine",
    "FleetResult": "mazebot.services.planner.fleet",
    **dict.fromkeys(("FleetRunResult", "RobotRun"), "mazebot.services.launch.fleetresult"),
    "Row": "mazebot.sweeps.runner",
}

__all__ = [
    "SENSING_MODES", "BagError", "ConfigError", "ExploreResult", "FleetResult",
    "FleetRunResult", "LaunchError", "Maze", "RobotRun",
    "MazeFormatError", "MazebotError", "Message", "Planner", "PlannerFailed", "Row",
    "RunFailed", "RunResult", "Sensing", "StackConfig", "SweepResult", "__version__",
    "explore", "explore_fleet", "generate_maze", "load_maze", "planners", "read_recording",
    "read_summary", "run", "run_fleet", "shipped_mazes", "sweep",
]
assert set(__all__) == {"__version__", *_WHERE}, "every public name has its module"


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'mazebot' has no attribute {name!r}")
    value = getattr(importlib.import_module(where), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
