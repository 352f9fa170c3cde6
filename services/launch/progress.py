"""``mazebot run``'s progress on a terminal: one line, redrawn in place.

Moves so far, the cell, how many cells the map knows (all four sides sensed), simulated time
and the real-time factor (simulated over wall time since the start). Redrawn at most every
``every_s`` of wall time; when stdout is not a terminal the run prints a line per cell
instead, as a log wants.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any

import numpy as np

from mazebot.common.messages import UNKNOWN, Plan, WallMap


def cells_known(m: WallMap) -> int:
    """Cells whose four sides the map knows."""
    h = np.asarray(m.h_walls).reshape(m.height + 1, m.width) != UNKNOWN
    v = np.asarray(m.v_walls).reshape(m.height, m.width + 1) != UNKNOWN
    return int((h[:-1] & h[1:] & v[:, :-1] & v[:, 1:]).sum())


class LiveLine:
    """The in-place progress line (see the module docstring)."""

    def __init__(self, *, enabled: bool, cells: int, t0: Callable[[], float],
                 out: IO[str] | None = None, every_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.enabled = enabled
        self.cells = cells
        self.known = 0
        self._t0 = t0
        self._out = out or sys.stdout
        self._every_s = every_s
        self._clock = clock
        self._version: int | None = None
        self._next = 0.0
        self._drawn = False
        self._text = ""

    def on_message(self, msg: Any, moves: int) -> None:
        """A message the run monitor received; ``moves`` so far."""
        if isinstance(msg, WallMap):
            if msg.version != self._version:
                self._version = msg.version
                self.known = cells_known(msg)
        elif isinstance(msg, Plan) and self.enabled:
            now = self._clock()
            if now < self._next:
                return
            self._next = now + self._every_s
            sim_s = msg.stamp_ns / 1e9
            wall = max(now - self._t0(), 1e-9)
            to_go = len(msg.path) - 1 if msg.path else "-"
            cell = (int(msg.arrived[0]), int(msg.arrived[1]))
            self._text = (f"  t_sim={sim_s:7.1f}s  moves {moves}  cell {cell}  cells known "
                          f"{self.known}/{self.cells}  plan {to_go} to go  "
                          f"{sim_s / wall:5.1f}x real time")
            self._out.write("\r" + self._text + "\x1b[K")
            self._out.flush()
            self._drawn = True

    def newline(self) -> None:
        """End the line in place, so what is printed next starts on its own."""
        if self._drawn:
            self._out.write("\n")
            self._out.flush()
            self._drawn = False
