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
planner and sensing, with the grid-level explorer.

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
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np

from mazebot.common.errors import MazebotError
from mazebot.common.grid import Edge, direction_of, edge_index
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import WALL, Cell
from mazebot.common.sensing import SENSING_MODES
from mazebot.services.planner.base import Planner
from mazebot.services.planner.competition import Strategy
from mazebot.services.planner.explore import ExploreResult, explore
from mazebot.services.planner.registry import PLANNERS, make_planner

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
        first, replan = timed(partial(_fresh, name, true.goals))
        rows.append({"size": n, "planner": name, "first_ms": first, "replan_ms": replan,
                     "first_ratio": first / b_first, "replan_ratio": replan / b_replan,
                     "replans": len(states) - 1})
    return rows


def optimal(r: ExploreResult) -> int:
    """The optimum of a generated maze's run (a generated maze always has a path)."""
    if r.optimal_moves is None:
        raise MazebotError(f"{r.planner}: a generated maze without a path to the goal")
    return r.optimal_moves


def explore_means(count: int, *, size: int = 16, braid: float = 0.5) -> list[dict[str, Any]]:
    mazes = [generate(size, size, seed=s, braid=braid) for s in range(count)]
    out = []
    for sensing in SENSING_MODES:
        for name in PLANNERS:
            rs = [explore(m, make_planner(name), sensing=sensing) for m in mazes]
            out.append({"planner": name, "sensing": sensing, "mazes": count,
                        "reached": sum(r.reached for r in rs),
                        "mean_moves": statistics.mean(r.moves for r in rs),
                        "mean_optimal": statistics.mean(optimal(r) for r in rs)})
    return out


def _competition_row(name: str, label: str, mazes: Sequence[Maze],
                     strategy: Strategy) -> dict[str, Any]:
    rs: list[ExploreResult] = [explore(m, make_planner(name), sensing="lidar",
                                       task="competition", strategy=strategy) for m in mazes]
    ratios: list[float] = []
    moves: dict[str, list[int]] = {"search": [], "prove": [], "return": []}
    bad = []
    for m, r in zip(mazes, rs, strict=True):
        if not (r.proven and r.speed_moves == r.optimal_moves):
            bad.append(m.name)
        for k in moves:
            moves[k].append(int(r.phases[k]["moves"]))
        ratios.append(sum(int(r.phases[k]["moves"]) for k in moves) / max(optimal(r), 1))
    return {"planner": label, "strategy": strategy, "mazes": len(mazes),
            "median_ratio": statistics.median(ratios),
            "median_moves": {k: statistics.median(v) for k, v in moves.items()},
            "median_optimal": statistics.median(optimal(r) for r in rs),
            "not_proven_or_not_optimal": bad}


def competition_figures(count: int, *, size: int = 16, braid: float = 0.5,
                        planners: Sequence[str] = ()) -> list[dict[str, Any]]:
    """The reference mouse and each planner on ``count`` braided mazes (lidar sensing)."""
    mazes = [generate(size, size, seed=s, braid=braid) for s in range(count)]
    ref = _competition_row("floodfill", "reference", mazes, "line")
    rows = [ref]
    for name in planners or list(PLANNERS):
        row = _competition_row(name, name, mazes, "home")
        row["gain"] = 1.0 - row["median_ratio"] / ref["median_ratio"]
        rows.append(row)
    ref["gain"] = 0.0
    return rows


def check_floors(rows: list[dict[str, Any]]) -> list[str]:
    """The floors the planners must meet; returns the failures. On a 16x16 map every
    planner replans in under 1 ms; on 256x256, D* Lite's replan is faster than the
    from-scratch BFS baseline."""
    fails = []
    for r in rows:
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
    p.add_argument("--planners", nargs="+", choices=sorted(PLANNERS), default=list(PLANNERS))
    p.add_argument("--explore", type=int, default=50, metavar="N",
                   help="also explore N braided 16x16 mazes (0: skip)")
    p.add_argument("--competition", type=int, default=30, metavar="N",
                   help="also run the competition task on N braided 16x16 mazes (0: skip)")
    p.add_argument("--physics", action="store_true",
                   help="also run the competition task in the physics stack on the seed maze "
                        "(dstar, lidar; with and without --diagonal): the speed run against "
                        "the robot's limits")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for n in args.sizes:
        rows += bench_size(n, discoveries=args.discoveries, planners=args.planners,
                           repeats=args.repeats)
    means = explore_means(args.explore) if args.explore > 0 else []
    comp = competition_figures(args.competition, planners=args.planners) \
        if args.competition > 0 else []
    fails = check_floors(rows)
    fails += [f"competition: {c['planner']} not proven or not optimal on "
              f"{', '.join(c['not_proven_or_not_optimal'])}"
              for c in comp if c["not_proven_or_not_optimal"]]
    physics: list[dict[str, Any]] = []
    if args.physics:
        from mazebot.bench.competition_physics import physics_figures

        physics, physics_fails = physics_figures()
        fails += physics_fails
    if args.json:
        print(json.dumps({"timings": rows, "explore": means, "competition": comp,
                          "physics": physics, "floor_failures": fails}))
    else:
        print(f"{'size':>5} {'planner':<12} {'first ms':>9} {'x base':>7} "
              f"{'replan ms':>10} {'x base':>7} {'replans':>7}")
        for r in rows:
            print(f"{r['size']:>5} {r['planner']:<12} {r['first_ms']:>9.3f} "
                  f"{r['first_ratio']:>7.2f} {r['replan_ms']:>10.3f} {r['replan_ratio']:>7.2f} "
                  f"{r['replans']:>7}")
        if means:
            print(f"\nexploration, {args.explore} braided 16x16 mazes (braid 0.5, 2x2 centre "
                  "goal): mean moves")
            for m in means:
                print(f"  {m['planner']:<10} {m['sensing']:<6} {m['mean_moves']:7.2f} "
                      f"(optimal {m['mean_optimal']:.2f}, reached {m['reached']}/{m['mazes']})")
        if comp:
            print(f"\ncompetition, {args.competition} braided 16x16 mazes, lidar sensing: "
                  "median (search + prove + return) / optimal moves")
            for c in comp:
                mm = c["median_moves"]
                print(f"  {c['planner']:<10} {c['strategy']:<5} {c['median_ratio']:6.3f}  "
                      f"gain {100 * c['gain']:+5.1f} %  (median moves: search {mm['search']:g}, "
                      f"prove {mm['prove']:g}, return {mm['return']:g}; optimal "
                      f"{c['median_optimal']:g})")
            print("  (the search's ties move a median over 50 mazes by several % either way: "
                  "docs/planners.md, \"What the choices are worth\")")
        if physics:
            from mazebot.bench.competition_physics import print_figures

            print_figures(physics)
        for f in fails:
            print(f"FLOOR FAILED: {f}", file=sys.stderr)
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
