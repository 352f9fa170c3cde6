"""``mazebot bench planner``: planning times per planner, against a from-scratch BFS baseline.

Scenario, per size (braided generated maze, start (0, 0), centre goals): the robot knows
nothing (free space) and plans: the **first plan**. Then, repeatedly, it moves one cell along
the current path and discovers **one wall**, the first wall of the true maze on that path, and
plans again: a **replan after one wall discovery**. The sequence of maps and robot cells is
fixed once (from the baseline's paths), so every planner and the baseline see the very same
graphs. Each planner keeps its state between calls, as in the service (D* Lite repairs).

Baseline: ``scipy.sparse.csgraph.breadth_first_order`` from scratch on each map: build the
CSR graph of passable edges (vectorised numpy), run the BFS, read the path to the nearest goal.
Times are wall-clock medians (``time.perf_counter_ns``), milliseconds; the ratio is planner
time / baseline time (< 1: faster than the baseline).

Also (``--explore N``): mean moves to the goal over N generated braided 16x16 mazes, per
planner and sensing, with the grid-level explorer. This table and the next are sweeps
(:mod:`mazebot.sweeps`, the rows of ``mazebot sweep --generate 16x16 --seeds 0-(N-1)
--braid 0.5``) on ``--jobs`` processes; ``--out`` keeps their folders. Each table is printed
as soon as it is done, with the sweep's progress lines on stderr meanwhile; a planner that
raises is a failed row (and a floor failure), not the end of the bench.

And (``--competition N``): the competition run (:mod:`mazebot.services.planner.competition`)
on N generated braided 16x16 mazes, lidar sensing: the median over the mazes of (search +
prove + return moves) / optimal moves, for the **reference mouse** (flood fill, proving on the
unknown edges of one shortest free-space path, nearest first: ``strategy="line"``) and for
each planner with the default proof strategy; "gain" is 1 - planner / reference (> 0: fewer
moves). Every run must end proven with a speed-run path as long as the true shortest path (a
floor). ``--physics``: the same task in the physics stack, the speed run against the robot's
limits (:mod:`.competition_physics`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from mazebot.common.grid import Edge, direction_of, edge_index
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import WALL, Cell
from mazebot.common.sensing import SENSING_MODES
from mazebot.services.planner.base import Planner
from mazebot.services.planner.registry import PLANNERS, make_planner
from mazebot.sweeps.runner import Row, error_text

State = tuple[Cell, Edge | None]


def csgraph_bfs(known: Maze, start: Cell, goals: Sequence[Cell]) -> list[Cell] | None:
    """From-scratch BFS with scipy on the free-space graph of ``known`` (unknown = open)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order

    w, h = known.width, known.height
    idx = np.arange(w * h).reshape(h, w)  # idx[y, x]
    east = known.v[:, 1:w] != WALL  # edge between (x, y) and (x + 1, y), shape (h, w - 1)
    north = known.h[1:h, :] != WALL  # edge between (x, y) and (x, y + 1), shape (h - 1, w)
    rows = np.concatenate([idx[:, :-1][east], idx[:-1, :][north]])
    cols = np.concatenate([idx[:, 1:][east], idx[1:, :][north]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)),
                       shape=(w * h, w * h)).tocsr()
    order, pred = breadth_first_order(graph, start[1] * w + start[0], directed=False,
                                      return_predecessors=True)
    hits = np.flatnonzero(np.isin(order, [g[1] * w + g[0] for g in goals]))
    if len(hits) == 0:
        return None
    target = int(order[hits[0]])  # BFS order: the first goal reached is the nearest
    path = [target]
    while path[-1] != start[1] * w + start[0]:
        path.append(int(pred[path[-1]]))
    return [(n % w, n // w) for n in reversed(path)]


def scenario(true: Maze, discoveries: int) -> list[State]:
    """The fixed sequence (robot cell, wall discovered) of the bench: first plan, then moves
    along the path with one wall found after each."""
    known = true.unknown_copy()
    cell = true.start
    states: list[State] = [(cell, None)]
    for _ in range(discoveries):
        path = csgraph_bfs(known, cell, true.goals)
        if path is None or len(path) < 3:
            break
        cell = path[1]
        edge = _first_wall(true, path[1:])
        if edge is None:
            break
        known.set_edge(edge, WALL)
        states.append((cell, edge))
    return states


def _first_wall(true: Maze, path: Sequence[Cell]) -> Edge | None:
    for a, b in zip(path, path[1:], strict=False):
        e = edge_index(a, direction_of(a, b))
        if true.edge(e) == WALL:
            return e
    return None


def _time_sequence(true: Maze, states: list[State],
                   plan: Callable[[Maze, Cell], list[Cell] | None]) -> list[float]:
    known = true.unknown_copy()
    times: list[float] = []
    for cell, edge in states:
        if edge is not None:
            known.set_edge(edge, WALL)
        t0 = time.perf_counter_ns()
        path = plan(known, cell)
        times.append((time.perf_counter_ns() - t0) / 1e6)
        if path is None:
            raise RuntimeError(f"no path at {cell}: the bench scenario is broken")
    return times


def _planner_fn(p: Planner, goals: Sequence[Cell]
                ) -> Callable[[Maze, Cell], list[Cell] | None]:
    def plan(known: Maze, cell: Cell) -> list[Cell] | None:
        return p.plan(known, cell, goals)
    return plan


def _fresh(name: str, goals: Sequence[Cell]) -> Callable[[Maze, Cell], list[Cell] | None]:
    return _planner_fn(make_planner(name), goals)


def bench_size(n: int, *, discoveries: int, planners: Sequence[str], seed: int = 1,
               repeats: int = 3) -> list[dict[str, Any]]:
    """Timings on one n x n maze: each sequence runs ``repeats`` times (a fresh planner each
    time), per-call medians across the runs, then the median over the replans."""
    true = generate(n, n, seed=seed, braid=0.5)
    states = scenario(true, discoveries)
    csgraph_bfs(Maze.empty(2, 2), (0, 0), [(1, 1)])  # import scipy outside the timings

    def timed(make: Callable[[], Callable[[Maze, Cell], list[Cell] | None]]
              ) -> tuple[float, float]:
        runs = np.array([_time_sequence(true, states, make()) for _ in range(max(1, repeats))])
        per_call = np.median(runs, axis=0)
        replan = float(np.median(per_call[1:])) if len(per_call) > 1 else float("nan")
        return float(per_call[0]), replan

    def baseline() -> Callable[[Maze, Cell], list[Cell] | None]:
        return lambda k, c: csgraph_bfs(k, c, true.goals)

    b_first, b_replan = timed(baseline)
    rows = [{"size": n, "planner": "csgraph-bfs", "first_ms": b_first, "replan_ms": b_replan,
             "first_ratio": 1.0, "replan_ratio": 1.0, "replans": len(states) - 1}]
    for name in planners:
        try:
            first, replan = timed(partial(_fresh, name, true.goals))
        except Exception as e:  # noqa: BLE001 - a broken plugin is a row, not the end
            rows.append({"size": n, "planner": name, "error": error_text(e)})
            continue
        rows.append({"size": n, "planner": name, "first_ms": first, "replan_ms": replan,
                     "first_ratio": first / b_first, "replan_ratio": replan / b_replan,
                     "replans": len(states) - 1})
    return rows


def _sweep(folder: Path, count: int, *, planners: Sequence[str], sensing: Sequence[str],
           task: str, strategy: str = "home", jobs: int | None, size: int = 16,
           braid: float = 0.5) -> list[Row]:
    """The sweep engine's rows for ``count`` generated braided mazes (seeds 0..count-1):
    the same rows as ``mazebot sweep --generate 16x16 --seeds 0-(count-1) --braid 0.5``. A
    planner that raises is failed rows, not the end of the bench."""
    import mazebot

    result = mazebot.sweep(generate=(size, size), seeds=range(count), braid=braid,
                           planners=planners, sensing=sensing,  # type: ignore[arg-type]
                           tasks=[task], strategies=[strategy],  # type: ignore[list-item]
                           out=folder, jobs=jobs, progress="lines")
    return result.rows


def explore_means(count: int, *, planners: Sequence[str], jobs: int | None = None,
                  folder: Path) -> list[dict[str, Any]]:
    """Mean moves to the goal per planner and sensing, from a sweep's rows."""
    rows = _sweep(folder, count, planners=planners, sensing=SENSING_MODES, task="reach",
                  jobs=jobs)
    out = []
    for sensing in SENSING_MODES:
        for name in planners:
            rs = [r for r in rows if r.planner == name and r.sensing == sensing]
            ok = [r for r in rs if r.status == "ok"]
            out.append({"planner": name, "sensing": sensing, "mazes": len(rs),
                        "reached": sum(r.reached for r in rs), "failed": len(rs) - len(ok),
                        "error": next((r.error for r in rs if r.status == "failed"), ""),
                        "mean_moves": statistics.mean(r.moves for r in ok) if ok else None,
                        "mean_optimal": (statistics.mean(r.optimal_moves or 0 for r in ok)
                                         if ok else None)})
    return out


def _competition_row(label: str, rows: Sequence[Row], strategy: str) -> dict[str, Any]:
    ok = [r for r in rows if r.status == "ok"]
    bad = [r.maze for r in ok if not (r.proven and r.speed_moves == r.optimal_moves)]
    moves = {k: [getattr(r, f"{k}_moves") or 0 for r in ok]
             for k in ("search", "prove", "return")}
    return {"planner": label, "strategy": strategy, "mazes": len(rows),
            "failed": len(rows) - len(ok),
            "error": next((r.error for r in rows if r.status == "failed"), ""),
            "median_ratio": (statistics.median(r.explore_ratio or 0.0 for r in ok)
                             if ok else None),
            "median_moves": {k: statistics.median(v) if v else None
                             for k, v in moves.items()},
            "median_optimal": (statistics.median(r.optimal_moves or 0 for r in ok)
                               if ok else None),
            "not_proven_or_not_optimal": bad}


def competition_figures(count: int, *, planners: Sequence[str], jobs: int | None = None,
                        folder: Path) -> list[dict[str, Any]]:
    """The reference mouse (flood fill, ``line`` proof) and each planner (``home``) on
    ``count`` braided mazes, lidar sensing, from two sweeps' rows."""
    ref_rows = _sweep(folder / "reference", count, planners=["floodfill"], sensing=["lidar"],
                      task="competition", strategy="line", jobs=jobs)
    rows = _sweep(folder / "planners", count, planners=planners, sensing=["lidar"],
                  task="competition", jobs=jobs)
    ref = _competition_row("reference", ref_rows, "line")
    ref["gain"] = 0.0
    out = [ref]
    for name in planners:
        row = _competition_row(name, [r for r in rows if r.planner == name], "home")
        row["gain"] = (1.0 - row["median_ratio"] / ref["median_ratio"]
                       if row["median_ratio"] is not None and ref["median_ratio"] else None)
        out.append(row)
    return out


def check_floors(rows: list[dict[str, Any]]) -> list[str]:
    """The floors the planners must meet; returns the failures. On a 16x16 map every
    planner replans in under 1 ms; on 256x256, D* Lite's replan is faster than the
    from-scratch BFS baseline."""
    fails = []
    for r in rows:
        if "error" in r:
            fails.append(f"{r['planner']} on {r['size']}x{r['size']}: {r['error']}")
            continue
        if r["size"] == 16 and r["planner"] != "csgraph-bfs" and r["replan_ms"] >= 1.0:
            fails.append(f"{r['planner']} replan on 16x16 took {r['replan_ms']:.3f} ms (>= 1)")
        if r["size"] == 256 and r["planner"] == "dstar" and r["replan_ratio"] >= 1.0:
            fails.append(f"dstar replan on 256x256 is {r['replan_ratio']:.2f}x the baseline")
    return fails


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench planner",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    p.add_argument("--discoveries", type=int, default=20,
                   help="wall discoveries (replans) per size")
    p.add_argument("--repeats", type=int, default=3, help="runs of each sequence")
    p.add_argument("--planners", nargs="+", default=list(PLANNERS), metavar="NAME",
                   help="planners to time and sweep: " + ", ".join(PLANNERS)
                        + " (default all; a plugin's name too)")
    p.add_argument("--explore", type=int, default=50, metavar="N",
                   help="also explore N braided 16x16 mazes (0: skip)")
    p.add_argument("--competition", type=int, default=30, metavar="N",
                   help="also run the competition task on N braided 16x16 mazes (0: skip)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes of the exploration and competition sweeps "
                        "(default: the CPU count)")
    p.add_argument("--out", type=Path, default=None,
                   help="keep the sweeps' folders here (default: a temporary folder)")
    p.add_argument("--physics", action="store_true",
                   help="also run the competition task in the physics stack on the seed maze "
                        "(dstar, lidar; with and without --diagonal): the speed run against "
                        "the robot's limits")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    unknown = [n for n in args.planners if n not in PLANNERS]
    if unknown:
        print(f"mazebot bench planner: error: --planners: {', '.join(unknown)} not one of "
              f"{', '.join(PLANNERS)}", file=sys.stderr)
        return 2

    def say(*text: str, flush: bool = False) -> None:
        if not args.json:  # --json prints one object at the end
            print(*text, flush=flush)
    rows: list[dict[str, Any]] = []
    say(f"{'size':>5} {'planner':<12} {'first ms':>9} {'x base':>7} "
        f"{'replan ms':>10} {'x base':>7} {'replans':>7}", flush=True)
    for n in args.sizes:
        size_rows = bench_size(n, discoveries=args.discoveries, planners=args.planners,
                               repeats=args.repeats)
        for r in size_rows:
            say(_timing_line(r), flush=True)
        rows += size_rows
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-") as scratch:
        folder = args.out if args.out is not None else Path(scratch)
        means: list[dict[str, Any]] = []
        if args.explore > 0:
            means = explore_means(args.explore, planners=args.planners, jobs=args.jobs,
                                  folder=folder / "explore")
            say(f"\nexploration, {args.explore} braided 16x16 mazes (braid 0.5, 2x2 centre "
                "goal): mean moves")
            for m in means:
                say(_explore_line(m), flush=True)
        comp: list[dict[str, Any]] = []
        if args.competition > 0:
            comp = competition_figures(args.competition, planners=args.planners,
                                       jobs=args.jobs, folder=folder / "competition")
            say(f"\ncompetition, {args.competition} braided 16x16 mazes, lidar sensing: "
                "median (search + prove + return) / optimal moves")
            for c in comp:
                say(_competition_line(c), flush=True)
            say(f"  (the search's ties move a median over {args.competition} mazes by several "
                "% either way: docs/planners.md, \"What the choices are worth\")")
    fails = check_floors(rows)
    fails += [f"competition: {c['planner']} not proven or not optimal on "
              f"{', '.join(c['not_proven_or_not_optimal'])}"
              for c in comp if c["not_proven_or_not_optimal"]]
    fails += [f"{c['planner']}: {c['failed']} failed runs: {c['error']}"
              for c in [*means, *comp] if c["failed"]]
    physics: list[dict[str, Any]] = []
    if args.physics:
        from mazebot.bench.competition_physics import physics_figures

        physics, physics_fails = physics_figures()
        fails += physics_fails
    if args.json:
        print(json.dumps({"timings": rows, "explore": means, "competition": comp,
                          "physics": physics, "floor_failures": fails}))
    else:
        if physics:
            from mazebot.bench.competition_physics import print_figures

            print_figures(physics)
        for f in fails:
            print(f"FLOOR FAILED: {f}", file=sys.stderr)
    return 1 if fails else 0


def _timing_line(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"{r['size']:>5} {r['planner']:<12} failed: {r['error']}"
    return (f"{r['size']:>5} {r['planner']:<12} {r['first_ms']:>9.3f} "
            f"{r['first_ratio']:>7.2f} {r['replan_ms']:>10.3f} {r['replan_ratio']:>7.2f} "
            f"{r['replans']:>7}")


def _explore_line(m: dict[str, Any]) -> str:
    if m["mean_moves"] is None:
        return f"  {m['planner']:<10} {m['sensing']:<6} failed: {m['error']}"
    failed = f", {m['failed']} failed" if m["failed"] else ""
    return (f"  {m['planner']:<10} {m['sensing']:<6} {m['mean_moves']:7.2f} "
            f"(optimal {m['mean_optimal']:.2f}, reached {m['reached']}/{m['mazes']}{failed})")


def _competition_line(c: dict[str, Any]) -> str:
    if c["median_ratio"] is None:
        return f"  {c['planner']:<10} {c['strategy']:<5} failed: {c['error']}"
    mm = c["median_moves"]
    gain = "" if c["gain"] is None else f"gain {100 * c['gain']:+5.1f} %  "
    return (f"  {c['planner']:<10} {c['strategy']:<5} {c['median_ratio']:6.3f}  {gain}"
            f"(median moves: search {mm['search']:g}, prove {mm['prove']:g}, return "
            f"{mm['return']:g}; optimal {c['median_optimal']:g})")


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
