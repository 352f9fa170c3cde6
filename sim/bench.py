"""``mazebot bench sim``: the simulator core alone (no Zenoh): real-time factor of stepping
plus scanning, and the cost of one scan, on the seed maze and a 16 x 16 maze."""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

import msgspec

from mazebot.common.config import override
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import load_maze

from .config import SimConfig
from .core import Simulation

#: Floors for a 2-core machine: stepping must leave headroom for the other services
#: sharing it, and a scan must stay a small part of a 100 ms tick.
MIN_REAL_TIME_FACTOR = 50.0
MAX_MS_PER_SCAN = 2.0


@dataclass(frozen=True)
class SimBench:
    maze: str
    cells: int
    wall_boxes: int
    ticks: int
    real_time_factor: float
    ms_per_tick: float
    ms_per_step_only_tick: float
    ms_per_scan: float
    collisions: int


def _median(values: list[float]) -> float:
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2


def spin_command(k: int) -> tuple[float, float]:
    """The bench's command at tick ``k`` (m/s, rad/s): spinning in place, the direction
    alternating every 20 ticks, so that no wall is touched and the scans sweep."""
    return 0.0, 1.5 if (k // 20) % 2 == 0 else -1.5


def bench_maze(maze: Maze, cfg: SimConfig, *, ticks: int, scans: int,
               chunk: int = 50) -> SimBench:
    """Run ``ticks`` ticks (a scan on every scan tick, odometry every tick) with a driving
    pattern that keeps the robot in its start cell, then time ``scans`` scans alone.

    Timed in chunks of ``chunk`` ticks (or 50 scans); figures are the median chunk, so a
    moment of contention from other processes on the machine does not decide the result.
    """
    with Simulation(maze, cfg) as sim:
        full: list[float] = []
        for c in range(0, ticks, chunk):
            t0 = time.perf_counter()
            for k in range(c, min(c + chunk, ticks)):
                sim.apply_command(*spin_command(k))
                sim.step_tick()
                if sim.scan_due():
                    sim.scan()
                sim.odometry()
            full.append((time.perf_counter() - t0) / (min(c + chunk, ticks) - c))
        step_only: list[float] = []
        for c in range(0, ticks, chunk):
            t0 = time.perf_counter()
            for k in range(c, min(c + chunk, ticks)):
                sim.apply_command(*spin_command(k))
                sim.step_tick()
            step_only.append((time.perf_counter() - t0) / (min(c + chunk, ticks) - c))
        per_scan: list[float] = []
        for _ in range(max(1, scans // 50)):
            t0 = time.perf_counter()
            for _ in range(50):
                sim.scan()
            per_scan.append((time.perf_counter() - t0) / 50)
        tick_s = _median(full)
        return SimBench(maze=maze.name or "?", cells=maze.width * maze.height,
                        wall_boxes=len(sim.world.boxes), ticks=ticks,
                        real_time_factor=cfg.tick_s / tick_s, ms_per_tick=tick_s * 1e3,
                        ms_per_step_only_tick=_median(step_only) * 1e3,
                        ms_per_scan=_median(per_scan) * 1e3,
                        collisions=sim.counters.collisions)


def table(rows: list[SimBench], cfg: SimConfig) -> str:
    head = (f"sim core, physics {cfg.physics_hz:g} Hz x {cfg.solver_iterations} solver "
            f"iterations, tick {cfg.tick_s} s, scan {cfg.scan_hz:g} Hz, {cfg.lidar_rays} rays")
    cols = f"{'maze':<14}{'cells':>6}{'boxes':>6}{'ticks':>7}{'RTF':>8}{'ms/tick':>9}" \
           f"{'ms/step':>9}{'ms/scan':>9}"
    lines = [head, cols]
    for r in rows:
        lines.append(f"{r.maze:<14}{r.cells:>6}{r.wall_boxes:>6}{r.ticks:>7}"
                     f"{r.real_time_factor:>7.0f}x{r.ms_per_tick:>9.3f}"
                     f"{r.ms_per_step_only_tick:>9.3f}{r.ms_per_scan:>9.3f}")
    lines.append(f"floors: RTF >= {MIN_REAL_TIME_FACTOR:g}x, scan <= {MAX_MS_PER_SCAN:g} ms "
                 "(ms/tick = physics + scan + odometry; ms/step = physics alone)")
    return "\n".join(lines)


def run(cfg: SimConfig, *, ticks: int, scans: int, size: int, seed: int) -> list[SimBench]:
    big = generate(size, size, seed=seed)
    big.name = big.name or f"gen{size}x{size}"
    return [bench_maze(m, cfg, ticks=ticks, scans=scans) for m in (load_maze(None), big)]


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench sim", description=__doc__)
    p.add_argument("--ticks", type=int, default=600, help="ticks per maze (default 600 = 60 s)")
    p.add_argument("--scans", type=int, default=500, help="scans timed alone per maze")
    p.add_argument("--size", type=int, default=16, help="side of the generated maze")
    p.add_argument("--seed", type=int, default=1, help="generator seed of the large maze")
    p.add_argument("--physics-hz", type=float, default=None)
    p.add_argument("--scan-hz", type=float, default=None)
    p.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when a figure misses its floor")
    args = p.parse_args(argv)
    cfg = override(SimConfig(), physics_hz=args.physics_hz, scan_hz=args.scan_hz)
    rows = run(cfg, ticks=args.ticks, scans=args.scans, size=args.size, seed=args.seed)
    load = os.getloadavg()[0]
    if args.json:
        print(msgspec.json.encode({"load_average_1min": load, "rows": rows}).decode())
    else:
        print(table(rows, cfg))
        print(f"load average (1 min) while measuring: {load:.2f} on {os.cpu_count()} CPUs")
    ok = all(r.real_time_factor >= MIN_REAL_TIME_FACTOR and r.ms_per_scan <= MAX_MS_PER_SCAN
             for r in rows)
    if not ok:
        print("below the floors")
    return 0 if ok or not args.check else 1
