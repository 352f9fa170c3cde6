"""``run.png``: the maze, the path traversed and the shortest path found side by side, as the
seed's two path figures (docs/seed.md#figures-reproduced); for the competition task, the
speed run's path too."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from mazebot.common.figfile import save_figure
from mazebot.common.maze import Maze
from mazebot.common.messages import UNKNOWN, WALL

if TYPE_CHECKING:
    import matplotlib.pyplot as plt

# pyplot is imported where a figure is drawn: it takes half a second, which every command
# importing the run monitor would otherwise pay before its first line (errors included).




def _draw_maze(ax: plt.Axes, maze: Maze, known: Maze | None) -> None:
    for x0, y0, x1, y1 in maze.wall_segments(WALL):
        ax.plot([x0, x1], [y0, y1], color="#bbbbbb", lw=3, solid_capstyle="round", zorder=1)
    if known is not None:
        for x0, y0, x1, y1 in known.wall_segments(WALL):
            ax.plot([x0, x1], [y0, y1], color="black", lw=3, solid_capstyle="round", zorder=2)
        for x0, y0, x1, y1 in known.wall_segments(UNKNOWN):
            ax.plot([x0, x1], [y0, y1], color="#dddddd", lw=0.8, ls=":", zorder=0)
    s = maze.cell_size_m
    sx, sy = maze.cell_center(maze.start)
    ax.plot(sx, sy, "s", color="tab:green", ms=12, zorder=4, label="start")
    for g in maze.goals:
        gx, gy = maze.cell_center(g)
        ax.plot(gx, gy, "*", color="gold", mec="black", ms=18, zorder=4)
    ax.set_xlim(-0.1 * s, (maze.width + 0.1) * s)
    ax.set_ylim(-0.1 * s, (maze.height + 0.1) * s)
    ax.set_aspect("equal")
    ax.set_xticks(range(0, maze.width + 1))
    ax.set_yticks(range(0, maze.height + 1))
    ax.grid(True, color="#f0f0f0", zorder=-1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _path(ax: plt.Axes, maze: Maze, cells: Sequence[Sequence[int]], **kw: object) -> None:
    if not cells:
        return
    pts = [maze.cell_center((int(c[0]), int(c[1]))) for c in cells]
    ax.plot([p[0] for p in pts], [p[1] for p in pts], zorder=3, **kw)  # type: ignore[arg-type]


def plot_run(maze: Maze, known: Maze | None, traversed: Sequence[Sequence[int]],
             shortest: Sequence[Sequence[int]], out: Path, *, title: str = "",
             trail: Sequence[tuple[float, float]] = (),
             speed_path: Sequence[Sequence[int]] | None = None) -> Path:
    """Draw the run's two panels into ``out`` (PNG); raises :class:`FigureError` when the
    file cannot be written (nothing is left at ``out`` then)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 6.5), constrained_layout=True)
    _draw_maze(a, maze, known)
    if trail:
        a.plot([p[0] for p in trail], [p[1] for p in trail], color="tab:blue", lw=1, alpha=0.5,
               zorder=3, label="robot trail (odom)")
    _path(a, maze, traversed, color="tab:blue", lw=2.5, marker="o", ms=4,
          label=f"traversed ({max(len(traversed) - 1, 0)} moves)")
    a.set_title("Path traversed")
    a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8)
    _draw_maze(b, maze, known)
    _path(b, maze, shortest, color="tab:red", lw=2.5, marker="o", ms=4,
          label=f"shortest found ({max(len(shortest) - 1, 0)} moves)")
    if speed_path:
        _path(b, maze, speed_path, color="tab:purple", lw=4, alpha=0.6, ls="--",
              label=f"speed run ({max(len(speed_path) - 1, 0)} moves)")
        b.set_title("Shortest path found and the speed run (final known map)")
    else:
        b.set_title("Shortest path found (final known map)")
    b.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, out, dpi=90)


#: One colour per robot of a fleet (matplotlib's tab10, then round again).
FLEET_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
                 "tab:pink", "tab:olive", "tab:cyan", "tab:gray")


def plot_fleet(maze: Maze, known: Maze | None, robots: Sequence[tuple[str, Sequence[Sequence[int]],
               Sequence[tuple[float, float]]]], out: Path, *, title: str = "") -> Path:
    """A fleet run's ``run.png``: the final shared map, and each robot's cells traversed and
    odometry trail in its own colour (``robots``: name, cells, trail)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 7.5), constrained_layout=True)
    _draw_maze(ax, maze, known)
    for k, (name, cells, trail) in enumerate(robots):
        colour = FLEET_COLOURS[k % len(FLEET_COLOURS)]
        if trail:
            ax.plot([p[0] for p in trail], [p[1] for p in trail], color=colour, lw=1,
                    alpha=0.5, zorder=3)
        _path(ax, maze, cells, color=colour, lw=2, marker="o", ms=3, alpha=0.8,
              label=f"{name} ({max(len(cells) - 1, 0)} moves)")
    ax.set_title("Each robot's path and trail (final shared map)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=4, fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, out, dpi=90)
