"""What the in-process launcher gives each service's ``thread(ctx)`` (common.pipeline)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from .bus import BaseBus, StopFlag
from .maze import Maze
from .pipeline import Service


class ThreadContext(Protocol):
    """What the in-process launcher gives a service's ``thread(ctx)``: the stack it is part
    of, and the means to run in it. ``thread`` builds the service (errors in its config
    surface here, before any thread starts) and returns the thread's target."""

    #: This service's row of the table.
    service: Service
    #: The stack's configuration (``services.launch.config.StackConfig``).
    stack: Any
    #: The true maze (the simulator's world; the planner and range detection read its size).
    maze: Maze
    #: The run folder.
    out: Path
    #: How far the simulator may run ahead of the recorder, simulated seconds (0: it does
    #: not wait for it).
    recorder_lag_s: float
    #: The planner's flags as on its command line (``--diagonal``, ``--task competition``).
    planner_flags: list[str]
    #: Set when this service should stop: the others first, then those that hear
    #: everything (recorder, view), so they keep the others' last messages.
    stop: StopFlag
    #: What a service leaves for the caller to reach (the live view's server, by name).
    handles: dict[str, Any]

    def bus(self) -> BaseBus:
        """A new session of this service on the stack's in-memory bus."""
        ...

    def config_path(self) -> Path:
        """This service's config file: the config folder's, or the shipped one."""
        ...

    def loop(self, bus: BaseBus, run: Callable[[StopFlag], int]) -> Callable[[], int]:
        """The thread target running ``run`` until :attr:`stop`, closing ``bus`` after."""
        ...

    def say(self, text: str) -> None:
        """Print a progress line (the run's own, e.g. the live view's URL)."""
        ...
