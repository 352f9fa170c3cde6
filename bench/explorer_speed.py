"""``mazebot bench explorer_speed``: grid competition runs per second in one process.

    mazebot bench explorer_speed [--count 30] [--planners dstar astar] [--repeats 3]

A sweep's unit of work: the grid-level explorer (:func:`mazebot.services.planner.explore.
explore`) running the competition task (search, prove, return, speed run) with LIDAR sensing
on generated braided mazes (16x16, braid 0.3, seeds 1..N: the same mazes every time), a
fresh planner per maze as a sweep makes it (its start-up is timed too). Time is this
process's CPU time (``time.process_time``): other work on a shared machine costs less
than in wall-clock time, but not nothing, so each maze counts its fastest of ``--repeats``
runs (default 3), and the planners take turns within each repeat, so their figures come
from the same minutes. Prints per planner the milliseconds per run and the runs per
second; the floor is ``--floor`` runs per second (default 25, what a sweep needs from each
process; 0: none), and the bench exits 1 when a planner is below it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.sensing import SENSING_MODES, Sensing
from mazebot.services.planner.explore import explore
from mazebot.services.planner.registry import PLANNERS, make_planner

#: Runs per second a sweep needs from each of its processes.
FLOOR_RUNS_PER_S = 25.0


def run_seconds(maze: Maze, planner: str, *, sensing: Sensing) -> float:
    """CPU seconds of one competition run on ``maze``, making the planner included."""
    t0 = time.process_time()
    explore(maze, make_planner(planner), sensing=sensing, task="competition")
    return time.process_time() - t0


def measure(mazes: list[Maze], planners: list[str], *, sensing: Sensing = "lidar",
            repeats: int = 1) -> list[dict[str, Any]]:
    """Per planner: the mean over ``mazes`` of each maze's fastest run (ms) and the runs
    per second that makes."""
    best = {p: [float("inf")] * len(mazes) for p in planners}
    for _ in range(repeats):
        for p in planners:  # taking turns: the same minutes of a shared machine for each
            for k, maze in enumerate(mazes):
                best[p][k] = min(best[p][k], run_seconds(maze, p, sensing=sensing))
    rows = []
    for p in planners:
        ms = 1000 * sum(best[p]) / len(mazes)
        rows.append({"planner": p, "ms_per_run": round(ms, 2),
                     "runs_per_s": round(1000 / ms, 1) if ms > 0 else float("inf")})
    return rows


def check_floor(rows: list[dict[str, Any]], floor: float) -> list[str]:
    """The planners below ``floor`` runs per second."""
    return [f"{r['planner']}: {r['runs_per_s']} runs/s (< {floor:g})"
            for r in rows if r["runs_per_s"] < floor]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mazebot bench explorer_speed",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=30, help="mazes, seeds 1..N (default 30)")
    ap.add_argument("--size", type=int, default=16, help="maze side in cells (default 16)")
    ap.add_argument("--braid", type=float, default=0.3,
                    help="fraction of dead ends removed (default 0.3)")
    ap.add_argument("--planners", nargs="+", default=["dstar", "astar"], metavar="NAME",
                    help="planners: " + ", ".join(PLANNERS) + " (default dstar astar)")
    ap.add_argument("--sensing", choices=SENSING_MODES, default="lidar")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of each maze; each counts its fastest (default 3)")
    ap.add_argument("--floor", type=float, default=FLOOR_RUNS_PER_S,
                    help=f"runs per second each planner must reach (default "
                         f"{FLOOR_RUNS_PER_S:g}; 0: no floor)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    unknown = [n for n in a.planners if n not in PLANNERS]
    if unknown:
        ap.error(f"--planners: {', '.join(unknown)} not one of {', '.join(PLANNERS)}")
    if a.count < 1 or a.repeats < 1 or a.size < 2 or not 0.0 <= a.braid <= 1.0:
        ap.error("--count and --repeats must be at least 1, --size at least 2, --braid in "
                 "[0, 1]")
    mazes = [generate(a.size, a.size, seed=s, braid=a.braid) for s in range(1, a.count + 1)]
    rows = measure(mazes, a.planners, sensing=a.sensing, repeats=a.repeats)
    fails = check_floor(rows, a.floor) if a.floor > 0 else []
    if a.json:
        print(json.dumps({"mazes": {"count": a.count, "size": a.size, "braid": a.braid},
                          "sensing": a.sensing, "repeats": a.repeats, "rows": rows,
                          "floor_runs_per_s": a.floor, "floor_failures": fails}))
    else:
        print(f"grid competition runs, {a.sensing} sensing, {a.count} generated "
              f"{a.size}x{a.size} mazes (braid {a.braid:g}), CPU time"
              + (f", fastest of {a.repeats} per maze" if a.repeats > 1 else ""))
        print(f"  {'planner':<12} {'ms/run':>8} {'runs/s':>8}")
        for r in rows:
            print(f"  {r['planner']:<12} {r['ms_per_run']:8.1f} {r['runs_per_s']:8.1f}")
    for f in fails:
        print(f"FLOOR FAILED: {f}", file=sys.stderr)
    return 1 if fails else 0


if __name__ == "__main__":
    raise SystemExit(main())
