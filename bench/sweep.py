"""``mazebot bench sweep``: what the sweep engine delivers on this machine.

1. **Grid**: 16x16 competition runs, LIDAR sensing, generated braided mazes (braid 0.3),
   D* Lite and A*: runs per second with ``--jobs 1`` (start-up included), with ``--jobs 2``
   and on a two-worker Dask ``LocalCluster`` (loopback), and whether all three give the same
   rows (timing fields aside). Floors: at least 25 runs/s per job; ``--jobs 2`` at least
   1.7x ``--jobs 1``; Dask at least 1.5x.
2. **Physics**: the whole stack on the in-memory bus, ``--record summary``, on generated 8x8
   braided mazes: runs per second with ``--jobs 1`` and ``--jobs 2`` (floor 1.6x), and each
   run's stepping factor (simulated seconds per wall second while stepping) against the
   simulator's own (``mazebot bench sim`` on the seed maze): floor 0.7x.

Ratios are measured in one run of this bench, on the same machine, one after another.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

GRID_JOBS_FLOOR = 1.7
DASK_FLOOR = 1.5
PHYSICS_JOBS_FLOOR = 1.6
RUNS_PER_S_FLOOR = 25.0
STEPPING_FLOOR = 0.7


def _spin(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i % 7
    return s


def machine_scaling(n: int = 4_000_000) -> float:
    """This machine's own speed-up of pure-Python work in 2 processes over 1: the ceiling
    of any ``--jobs 2`` figure here (a VM's two CPUs rarely give 2x)."""
    import multiprocessing
    import time

    t = time.perf_counter()
    _spin(n)
    _spin(n)
    one = time.perf_counter() - t
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # started before the clock
        t = time.perf_counter()
        pool.map(_spin, [n, n])
        two = time.perf_counter() - t
    return one / two


def _same(a: Any, b: Any) -> bool:
    return [r.comparable() for r in a.rows] == [r.comparable() for r in b.rows]


def grid(folder: Path, seeds: int, *, dask: bool) -> tuple[list[str], list[str]]:
    import mazebot

    def sweep(name: str, **kw: Any) -> Any:
        return mazebot.sweep(generate="16x16", seeds=f"1-{seeds}", braid=0.3,
                             planners=["dstar", "astar"], sensing=["lidar"],
                             tasks=["competition"], out=folder / name, **kw)

    one = sweep("jobs1", jobs=1)
    two = sweep("jobs2", jobs=2)
    lines = [f"grid: {one.total} runs (16x16 competition, lidar, braid 0.3, dstar and astar)",
             f"  --jobs 1   {one.runs_per_s:7.1f} runs/s (start-up included)",
             f"  --jobs 2   {two.runs_per_s:7.1f} runs/s = {two.runs_per_s / one.runs_per_s:.2f}x"
             f"; same rows: {_same(one, two)}"]
    fails = []
    if one.runs_per_s < RUNS_PER_S_FLOOR:
        fails.append(f"grid --jobs 1: {one.runs_per_s:.1f} runs/s < {RUNS_PER_S_FLOOR}")
    if two.runs_per_s < GRID_JOBS_FLOOR * one.runs_per_s:
        fails.append(f"grid --jobs 2: {two.runs_per_s / one.runs_per_s:.2f}x < "
                     f"{GRID_JOBS_FLOOR}x")
    if not _same(one, two):
        fails.append("grid: --jobs 1 and --jobs 2 rows differ")
    if dask:
        import distributed

        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                      silence_logs=40) as cluster:
            d = sweep("dask", dask=cluster)
        lines.append(f"  dask, 2 workers {d.runs_per_s:7.1f} runs/s = "
                     f"{d.runs_per_s / one.runs_per_s:.2f}x (cluster start-up not included); "
                     f"same rows: {_same(one, d)}")
        if d.runs_per_s < DASK_FLOOR * one.runs_per_s:
            fails.append(f"grid dask: {d.runs_per_s / one.runs_per_s:.2f}x < {DASK_FLOOR}x")
        if not _same(one, d):
            fails.append("grid: --jobs 1 and dask rows differ")
    return lines, fails


def physics(folder: Path, runs: int) -> tuple[list[str], list[str]]:
    import mazebot
    from mazebot.sim.bench import bench_maze
    from mazebot.sim.config import SimConfig

    def sweep(name: str, jobs: int) -> Any:
        return mazebot.sweep(generate="8x8", seeds=f"1-{runs}", braid=0.3, planners=["dstar"],
                             sensing=["lidar"], tasks=["reach"], level="physics",
                             out=folder / name, jobs=jobs)

    one = sweep("physics1", 1)
    two = sweep("physics2", 2)
    sim = bench_maze(mazebot.load_maze("seed"), SimConfig(), ticks=600, scans=100)
    stepping = [r.stepping_factor for r in one.rows if r.stepping_factor]
    med = statistics.median(stepping) if stepping else 0.0
    lines = [f"physics: {one.total} runs (8x8 reach, lidar, braid 0.3, dstar; in-memory bus, "
             "--record summary)",
             f"  --jobs 1   {one.runs_per_s:7.3f} runs/s",
             f"  --jobs 2   {two.runs_per_s:7.3f} runs/s = {two.runs_per_s / one.runs_per_s:.2f}x"
             f"; same rows: {_same(one, two)}",
             f"  stepping   median {med:.1f}x real time per run (--jobs 1) against the "
             f"simulator's own {sim.real_time_factor:.1f}x = {med / sim.real_time_factor:.2f}x"]
    fails = []
    if two.runs_per_s < PHYSICS_JOBS_FLOOR * one.runs_per_s:
        fails.append(f"physics --jobs 2: {two.runs_per_s / one.runs_per_s:.2f}x < "
                     f"{PHYSICS_JOBS_FLOOR}x")
    if med < STEPPING_FLOOR * sim.real_time_factor:
        fails.append(f"physics stepping: {med / sim.real_time_factor:.2f}x < {STEPPING_FLOOR}x")
    if not _same(one, two):
        fails.append("physics: --jobs 1 and --jobs 2 rows differ")
    failed = [r.key for r in one.rows + two.rows if r.status == "failed"]
    if failed:
        fails.append(f"physics: failed runs {failed}")
    return lines, fails


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=100,
                   help="grid mazes (two planners each: 200 runs by default)")
    p.add_argument("--physics-runs", type=int, default=8, help="physics runs (0: skip)")
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-sweep-") as scratch:
        print(f"machine: pure-Python work in 2 processes runs {machine_scaling():.2f}x one "
              "(the ceiling of a --jobs 2 figure here)", flush=True)
        lines, fails = grid(Path(scratch), a.seeds, dask=not a.no_dask)
        print("\n".join(lines), flush=True)
        if a.physics_runs > 0:
            more, more_fails = physics(Path(scratch), a.physics_runs)
            print("\n".join(more), flush=True)
            fails += more_fails
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for f in fails:
        print(f"FLOOR FAILED: {f}", file=sys.stderr)
    return 1 if fails else 0
