"""Type-checked, never run: what a user's mypy sees of mazebot (``.ci/run`` checks it from
the editable install and from the installed wheel). The one line marked ``canary`` must be
the only error: if mazebot's types were invisible (Any), it would pass unflagged."""

from __future__ import annotations

import mazebot
from mazebot.common.maze import Maze

maze: Maze = mazebot.load_maze("seed")
generated: mazebot.Maze = mazebot.generate_maze(8, 8, seed=1, braid=0.3)
result: mazebot.RunResult = mazebot.run(maze, bus="memory", record="none")
moves: int = result.moves
explored: mazebot.ExploreResult = mazebot.explore(generated, planner="astar", sensing="lidar")
names: list[str] = mazebot.planners()
version: str = mazebot.__version__
for message in mazebot.read_recording("run.mcap"):
    stamp: int = message.log_time_ns

canary: int = mazebot.load_maze("seed")  # canary
