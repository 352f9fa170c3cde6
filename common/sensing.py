"""The sensing modes, declared once: what range detection reports of the walls around the
robot, and what the grid-level explorer senses (docs/conventions.md).

- ``cell``: the four walls of the cell the robot is in, as the seed's range detection
  (docs/seed.md);
- ``lidar``: also the walls of the cells the scan sees down open corridors.

Every config field, flag and loop over the modes takes them from here.
"""

from __future__ import annotations

from typing import Literal, get_args

Sensing = Literal["cell", "lidar"]
#: The modes in their documented order; ``choices=`` of every ``--sensing`` flag.
SENSING_MODES: tuple[Sensing, ...] = get_args(Sensing)


def check_sensing(mode: str) -> Sensing:
    """``mode`` when it is a sensing mode; else a ConfigError naming the known ones."""
    from .errors import ConfigError

    for known in SENSING_MODES:
        if mode == known:
            return known
    raise ConfigError(f"sensing: unknown mode {mode!r}; known: {', '.join(SENSING_MODES)}")
