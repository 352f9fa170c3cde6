"""``mazebot bench range``: milliseconds per scan of the range detector in each mode.

Scans are synthesised beforehand along the shortest path of a generated maze (default
16 x 16, braided), so only :meth:`RangeDetector.update` is timed. Every scan is timed, also
those the detector decides not to integrate; ``integrated`` says how many it used, and
``lidar (every scan)`` times the lidar evidence with the travel gate off.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import LaserScan, Odometry

from . import kernel
from .core import MODES, RangeDetector
from .params import DetectorParams
from .synth import ScanSpec, ScanSynth, drive, path_poses

FLOOR_LIDAR_MS = 5.0


def workload(maze: Maze, *, seed: int, noise_sigma_m: float = 0.01
             ) -> list[tuple[LaserScan, Odometry]]:
    """(scan, odom) pairs along the maze's shortest path."""
    path = maze.shortest_path(unknown_open=False) or [maze.start]
    synth = ScanSynth(maze, ScanSpec(noise_sigma_m=noise_sigma_m),
                      rng=np.random.default_rng(seed))
    return list(drive(synth, path_poses(maze, path)))


def time_mode(maze: Maze, pairs: list[tuple[LaserScan, Odometry]], mode: str, *,
              params: DetectorParams | None = None) -> dict[str, float]:
    """Per-scan timings (ms) of one mode over ``pairs``, and how the map came out."""
    det = RangeDetector(maze.width, maze.height, maze.cell_size_m, mode, params=params)
    times = []
    for scan, odom in pairs:
        t0 = time.perf_counter()
        det.update(scan, odom)
        times.append((time.perf_counter() - t0) * 1000.0)
    known_h = det.map.h != -1
    known_v = det.map.v != -1
    wrong = int(np.count_nonzero(det.map.h[known_h] != maze.h[known_h])
                + np.count_nonzero(det.map.v[known_v] != maze.v[known_v]))
    times.sort()
    return {"mean_ms": statistics.fmean(times), "p95_ms": times[int(0.95 * (len(times) - 1))],
            "max_ms": times[-1], "scans": float(len(times)), "integrated": float(det.integrated),
            "known": float(det.known()), "wrong": float(wrong)}


def run(size: int, *, seed: int, braid: float, repeat: int) -> dict[str, dict[str, float]]:
    maze = generate(size, size, seed=seed, braid=braid)
    pairs = workload(maze, seed=seed)
    # Compiled (or loaded from numba's cache) before the clock: a process does it once.
    time_mode(maze, pairs[:20], "lidar", params=DetectorParams(min_travel_m=0.0))
    rows: dict[str, dict[str, float]] = {}
    for _ in range(repeat):
        for name, mode, params in (*((m, m, None) for m in MODES),
                                   ("lidar (every scan)", "lidar",
                                    DetectorParams(min_travel_m=0.0))):
            r = time_mode(maze, pairs, mode, params=params)
            if name not in rows or r["mean_ms"] < rows[name]["mean_ms"]:
                rows[name] = r
    return rows


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench range", description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=16, help="maze width and height (default 16)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--braid", type=float, default=0.5)
    p.add_argument("--repeat", type=int, default=3, help="runs per mode; the best is shown")
    args = p.parse_args(argv)
    rows = run(args.size, seed=args.seed, braid=args.braid, repeat=args.repeat)
    how = ("compiled with numba" if kernel.kernels() is not None else
           f"the NumPy reference (no numba, or {kernel.JIT_ENV}=0)")
    print(f"range detection on a {args.size}x{args.size} maze (seed {args.seed}, braid "
          f"{args.braid:g}), 360-ray scans along its shortest path; lidar evidence {how}")
    print(f"{'mode':<20}{'ms/scan':>9}{'p95':>8}{'max':>8}{'scans':>7}{'used':>6}"
          f"{'known':>7}{'wrong':>7}")
    for name, r in rows.items():
        print(f"{name:<20}{r['mean_ms']:>9.3f}{r['p95_ms']:>8.3f}{r['max_ms']:>8.3f}"
              f"{r['scans']:>7.0f}{r['integrated']:>6.0f}{r['known']:>7.0f}{r['wrong']:>7.0f}")
    worst = rows["lidar (every scan)"]["mean_ms"]
    ok = worst <= FLOOR_LIDAR_MS
    print(f"lidar floor {FLOOR_LIDAR_MS:g} ms/scan: {'met' if ok else 'MISSED'} "
          f"({worst:.3f} ms per integrated scan)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(cli())
