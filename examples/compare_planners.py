"""Compare planners on a few generated mazes with mazebot's Python API (docs/api.md).

    python examples/compare_planners.py [--mazes 4] [--size 8] [--physics]

Each planner explores each maze on the grid (``mazebot.explore``); with ``--physics`` the
first maze is also run through the whole stack on the in-memory bus (``mazebot.run``,
nothing written). Prints one table row per planner.
"""

from __future__ import annotations

import argparse
import statistics

import mazebot


def main(mazes: int, size: int, physics: bool) -> int:
    grid = [mazebot.generate_maze(size, size, seed=seed, braid=0.3) for seed in range(mazes)]
    print(f"{'planner':<10} {'reached':>7} {'moves/optimal':>13} {'physics moves':>13}")
    for name in ("seed", "astar", "dstar", "floodfill"):
        runs = [mazebot.explore(m, planner=name, sensing="lidar") for m in grid]
        ratio = statistics.median(r.moves / r.optimal_moves for r in runs)
        physical = ""
        if physics:
            result = mazebot.run(grid[0], planner=name, sensing="lidar", bus="memory",
                                 record="none")
            physical = str(result.moves) if result.reached else result.outcome
        reached = sum(r.reached for r in runs)
        print(f"{name:<10} {reached:>3}/{len(runs):<3} {ratio:>13.3f} {physical:>13}")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mazes", type=int, default=4, help="how many generated mazes")
    p.add_argument("--size", type=int, default=8, help="their width and height, cells")
    p.add_argument("--physics", action="store_true", help="also run the first in physics")
    a = p.parse_args()
    raise SystemExit(main(a.mazes, a.size, a.physics))
