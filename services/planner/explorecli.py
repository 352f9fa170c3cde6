"""``mazebot explore``: one robot (:mod:`.explore`) or a fleet (:mod:`.fleet`, ``--robots N``
or ``--task map``) on the grid, without physics."""

from __future__ import annotations

import argparse
import sys

import msgspec

from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.mazeio import load_maze, maze_file

from . import explore as single
from .explore import PlannerFailed, check_explore_size
from .fleet import (
    FLEET_TASKS,
    MAX_ROBOTS,
    FleetResult,
    add_fleet_args,
    explore_fleet,
    parse_starts,
)
from .registry import make_planner


def parser() -> argparse.ArgumentParser:
    p = single.parser()
    for action in p._actions:
        if action.dest == "task":
            action.choices = FLEET_TASKS
            action.help = (f"{action.help}; map (a fleet's task): until every edge reachable "
                           "from the start is known")
    add_fleet_args(p, default=1,
                   robots_help=f"robots exploring together, sharing one map (1 to "
                               f"{MAX_ROBOTS}; docs/fleet.md); more than 1, or --task map, "
                               "prints rounds")
    return p


def _cells(cells: list[tuple[int, int]]) -> str:
    return " ".join(f"({x},{y})" for x, y in cells)


def fleet_report(r: FleetResult) -> str:
    """The human-readable summary of a fleet run."""
    lines = [f"fleet of {r.robots}, planner {r.planner}, sensing {r.sensing}, task {r.task}",
             f"{r.status} after {r.rounds} rounds (a round: one move or wait of every "
             f"robot), {r.moves} moves in all"]
    for b in r.per_robot:
        lines.append(f"  {b.name}: {b.moves} moves from {b.start}, {b.waits} waits, "
                     f"{b.yields} yields" + (", stalled" if b.stalled else ""))
    lines.append(f"map: {r.known_edges} edges known ({r.reachable_edges} reachable from the "
                 f"start); {r.conflicts} conflicts between robots; {r.head_on} head-on "
                 f"meetings; {r.robot_contacts} robot contacts")
    if r.task == "reach" and r.robot:
        lines.append(f"goal reached by {r.robot}")
    if r.task == "competition":
        lines.append("phases (rounds): " + ", ".join(f"{p} {n}" for p, n in r.phases.items()))
        lines.append(f"proven: {'yes' if r.proven else 'no'}")
        if r.speed_path:
            lines.append(f"speed run by {r.robot}: {_cells(r.speed_path)}, "
                         f"{r.speed_moves} moves")
    lines.append("optimal (whole maze known): " + (f"{r.optimal_moves} moves"
                                                   if r.optimal_moves is not None else "none"))
    return "\n".join(lines)


def fleet_main(args: argparse.Namespace) -> int:
    maze = load_maze(maze_file(args.maze) if args.maze is not None else None,
                     check_reachable=False)
    check_explore_size(maze, max_side=args.max_size, source=f"--maze {maze.source}")
    if not 1 <= args.robots <= MAX_ROBOTS:
        raise ConfigError(f"--robots: {args.robots} is not in 1..{MAX_ROBOTS}")
    if args.diagonal:
        raise ConfigError("--diagonal: a fleet moves on the four neighbours only")
    if args.objective != "cells":
        raise ConfigError("--objective: a fleet proves the fewest cells only")
    if args.plans or args.max_moves is not None:
        raise ConfigError("--plans, --max-moves: a fleet has neither (it counts rounds)")
    starts = parse_starts(args.starts, maze=maze) if args.starts is not None else None
    if starts is not None and len(starts) != args.robots:
        raise ConfigError(f"--starts: {len(starts)} cells for {args.robots} robots")
    planners = [make_planner(args.planner) for _ in range(args.robots)]
    result = explore_fleet(maze, planners, sensing=args.sensing, task=args.task,
                           starts=starts)
    print(msgspec.json.encode(result).decode() if args.json else fleet_report(result))
    return single.exit_code(maze, unreachable=result.optimal_moves is None and
                            args.task != "map", done=result.done,
                            why=f"task not done ({result.status})")


def cli(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    fleet = args.robots != 1 or args.starts is not None or args.task == "map"
    try:
        return fleet_main(args) if fleet else single.main(args)
    except PlannerFailed as e:  # a bug in the planner, not bad input: the run failed
        print(f"mazebot explore: {e}", file=sys.stderr)
        return 1
    except MazebotError as e:
        print(f"mazebot explore: error: {e}", file=sys.stderr)
        return 2
