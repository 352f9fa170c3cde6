"""Ticks per second of the fleet simulator against the lone robot's, one process, no Zenoh.

    python -m mazebot.bench.fleet_sim [--robots 4 16] [--ticks 300] [--size 16] [--seed 1]

Every tick each robot is commanded, the one world steps, and each robot's odometry and
LIDAR scan are taken (``scan_hz`` = the tick rate, the default). Robots spin in place in
their own cells (alternating direction, as ``mazebot bench sim`` drives), so no contact
shortens a step. Figures are the median of chunks of 50 ticks, so a moment of contention
from other processes does not decide them; ``real time`` is simulated seconds per second.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import Cell
from mazebot.sim.config import SimConfig
from mazebot.sim.core import Simulation
from mazebot.sim.fleet import FleetSimulation

CHUNK = 50


def spread_starts(maze: Maze, n: int) -> list[Cell]:
    """``n`` distinct cells spread over the maze, row by row."""
    cells = list(maze.cells())
    return [cells[(k * len(cells)) // n] for k in range(n)]


def _median_s(tick: Callable[[int], None], ticks: int) -> float:
    chunks = []
    for c in range(0, ticks, CHUNK):
        t0 = time.perf_counter()
        for k in range(c, min(c + CHUNK, ticks)):
            tick(k)
        chunks.append((time.perf_counter() - t0) / (min(c + CHUNK, ticks) - c))
    chunks.sort()
    return chunks[len(chunks) // 2]


def _spin(k: int) -> float:
    return 1.5 if (k // 20) % 2 == 0 else -1.5


def lone_tick_s(maze: Maze, cfg: SimConfig, ticks: int) -> float:
    with Simulation(maze, cfg) as s:
        def tick(k: int) -> None:
            s.apply_command(0.0, _spin(k))
            s.step_tick()
            s.odometry()
            s.scan()
        return _median_s(tick, ticks)


def fleet_tick_s(maze: Maze, cfg: SimConfig, n: int, ticks: int) -> tuple[float, int]:
    """Seconds per tick of a fleet of ``n``, and the contacts it had (should be 0)."""
    with FleetSimulation(maze, cfg, spread_starts(maze, n)) as f:
        def tick(k: int) -> None:
            for r in range(f.n):
                f.apply_command(r, 0.0, _spin(k))
            f.step_tick()
            for r in range(f.n):
                f.odometry(r)
                f.scan(r)
        seconds = _median_s(tick, ticks)
        return seconds, sum(c.collisions + c.robot_contacts for c in f.counters)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mazebot.bench.fleet_sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, nargs="+", default=[4], help="fleet sizes (default 4)")
    p.add_argument("--ticks", type=int, default=300, help="ticks per run (default 300)")
    p.add_argument("--size", type=int, default=16, help="side of the generated maze")
    p.add_argument("--seed", type=int, default=1, help="generator seed of the maze")
    args = p.parse_args(argv)
    cfg = SimConfig()
    maze = generate(args.size, args.size, seed=args.seed)
    rows = [("Simulation (lone robot)", 1, lone_tick_s(maze, cfg, args.ticks), 0)]
    for n in [1, *args.robots]:
        s, contacts = fleet_tick_s(maze, cfg, n, args.ticks)
        rows.append((f"FleetSimulation n={n}", n, s, contacts))
    print(f"{maze.name}, {args.ticks} ticks, physics {cfg.physics_hz:g} Hz x "
          f"{cfg.substeps} substeps, a {cfg.lidar_rays}-ray scan per robot per tick")
    print(f"{'':<26}{'ticks/s':>9}{'ms/tick':>9}{'real time':>11}{'ms/robot':>10}{'contacts':>10}")
    for name, n, s, contacts in rows:
        print(f"{name:<26}{1 / s:>9.0f}{s * 1e3:>9.3f}{cfg.tick_s / s:>10.0f}x"
              f"{s * 1e3 / n:>10.3f}{contacts:>10}")
    print(f"load average (1 min) while measuring: {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
