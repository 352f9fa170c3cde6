"""``mazebot maze show FILE`` and ``mazebot maze gen ...``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import MazebotError
from .mazegen import generate
from .mazeio import load_maze, no_path_line, save_maze, write_ascii


def show(path: Path | None) -> int:
    # A maze whose goal is unreachable is still shown, and said so (no_path_line).
    maze = load_maze(path, check_reachable=False)
    print(write_ascii(maze), end="")
    path_cells = maze.shortest_path(unknown_open=False)
    print(f"name:   {maze.name}")
    print(f"size:   {maze.width} x {maze.height} cells, {maze.cell_size_m:g} m each")
    print(f"start:  {maze.start}")
    print(f"goals:  {' '.join(str(g) for g in maze.goals)}")
    if path_cells is None:
        print("shortest path: none")
        print(no_path_line("maze show", maze.source or maze.name), file=sys.stderr)
        return 1
    print(f"shortest path: {len(path_cells) - 1} moves")
    print("  " + " ".join(f"({x},{y})" for x, y in path_cells))
    return 0


#: The largest side ``maze gen`` makes: what a WallMap message carries (the simulator takes
#: up to 64, see mazebot.sim.config.MAX_MAZE_SIDE).
MAX_GEN_SIDE = 1024


def gen(width: int, height: int, *, seed: int, braid: float, out: Path) -> int:
    for flag, n in (("--width", width), ("--height", height)):
        if not 1 <= n <= MAX_GEN_SIDE:
            raise MazebotError(f"{flag}: expected 1 to {MAX_GEN_SIDE} cells (a maze is at "
                               f"least 1x1), got {n}")
    if not 0.0 <= braid <= 1.0:  # also refuses nan
        raise MazebotError(f"--braid: expected a fraction in [0, 1], got {braid:g}")
    if out.suffix == ".maz" and (width, height) != (16, 16):
        raise MazebotError(f"--out {out}: a .maz file holds a 16x16 maze only, not "
                           f"{width}x{height}")
    if not out.parent.is_dir():
        raise MazebotError(f"--out {out}: no such folder {out.parent}")
    maze = generate(width, height, seed=seed, braid=braid)
    try:
        save_maze(maze, out)
    except OSError as e:
        raise MazebotError(f"--out {out}: cannot write: {e.strerror}") from e
    p = maze.shortest_path(unknown_open=False)
    print(f"wrote {out}: {width}x{height}, seed {seed}, braid {braid:g}, "
          f"shortest path {len(p) - 1 if p else 'none'} moves")
    return 0


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot maze", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("show", help="print a maze, its size, start, goals, shortest path")
    s.add_argument("file", type=Path, nargs="?", default=None,
                   help="maze file (ASCII, mms num or .maz); default the seed maze")
    g = sub.add_parser("gen", help="generate a random maze")
    g.add_argument("--width", type=int, required=True)
    g.add_argument("--height", type=int, required=True)
    g.add_argument("--seed", type=int, required=True)
    g.add_argument("--braid", type=float, default=0.0,
                   help="fraction of dead ends removed (0 perfect .. 1 none)")
    g.add_argument("--out", type=Path, required=True,
                   help="output file; .maz for binary, .num for mms num, else ASCII")
    a = p.parse_args(argv)
    try:
        if a.cmd == "show":
            return show(a.file)
        return gen(a.width, a.height, seed=a.seed, braid=a.braid, out=a.out)
    except (MazebotError, ValueError) as e:
        print(f"mazebot maze: error: {e}", file=sys.stderr)
        return 2
