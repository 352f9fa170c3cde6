"""The grid-level explorer: the seed's exploration without physics.

The robot starts knowing nothing (every edge unknown), senses, plans from its cell to the goal
under the free-space assumption, moves one cell along the plan, senses again, replans, ...
until it stands on a goal cell or no path is left (the seed's "queue empty":
docs/seed.md#replanning-and-end-conditions).

Sensing:
- ``cell``: the four walls of each cell the robot enters (the start cell too), as the seed's
  range detection did;
- ``lidar``: also the four walls of every cell reached by going straight from the robot's cell
  through open walls, up to 3 cells, in each of the four directions (what a 3.5 m LIDAR sees
  down corridors in a 1 m maze).

``mazebot explore --maze FILE --planner P --sensing cell|lidar [--diagonal] [--json]`` prints
the traversal, the move count and the shortest path in the final known map; exit 0 when the
goal was reached, 1 when there is no path (or the move limit ran out). It takes mazes up to
64x64 cells (``--max-size N`` for larger ones; 128x128 takes minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator, Sequence
from typing import Any

import msgspec

from mazebot.common import grid
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.grid import DIRECTION_ORDER, Grid, path_cost
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze, maze_file, no_path_line
from mazebot.common.messages import OPEN, Cell
from mazebot.common.sensing import SENSING_MODES, Sensing
from mazebot.common.timemodel import ModelLimits, fastest, path_s

from .base import Planner
from .competition import (
    OBJECTIVE_HELP,
    OBJECTIVES,
    PHASES,
    TASKS,
    Competition,
    Objective,
    Strategy,
    Task,
    prove_state,
)
from .registry import make_planner, planner_names

LIDAR_CELLS = 3
#: The speed run's limits for the model times (the shipped controller.toml's).
LIMITS = ModelLimits()
#: The largest side ``mazebot explore`` takes unless ``--max-size`` says otherwise: a move
#: replans over the whole grid, so a perfect maze's exploration grows as the fourth power of
#: its side (here, on a loaded 2-CPU machine: 64x64 took 2 to 30 s depending on the maze and
#: planner, 128x128 four to five minutes). The simulator's limit is the same 64 for a reason
#: of its own (mazebot.sim.config.MAX_MAZE_SIDE).
MAX_EXPLORE_SIDE = 64


class ExploreResult(msgspec.Struct, frozen=True, kw_only=True):
    """What one exploration did. Cells are (x, y)."""

    planner: str
    sensing: str
    diagonal: bool
    reached: bool
    status: str  # "reached", "no_path" or "move_limit"
    traversed: list[Cell]
    moves: int
    distance_cells: float
    shortest: list[Cell]
    shortest_moves: int
    #: None: the goal cannot be reached, even with the whole maze known.
    optimal_moves: int | None
    first_plan: list[Cell]
    plans: list[list[Cell]]
    known_edges: int
    task: str = "reach"
    #: competition: the shortest path is proven on known-open edges (reach: False).
    proven: bool = False
    speed_path: list[Cell] = msgspec.field(default_factory=list)
    speed_moves: int = 0
    speed_distance_cells: float = 0.0
    #: moves per phase (competition): search, prove, return, speed_run, and the model time
    #: of what each drove (docs/planners.md#the-time-model).
    phases: dict[str, dict[str, float]] = msgspec.field(default_factory=dict)
    #: competition: what the proof optimised ("cells" or "time"), the speed path's model
    #: time, search + prove + return in the model, and the time-optimal path's model time
    #: with the whole maze known (both paths' first turn free: equal when it is optimal).
    objective: str = ""
    speed_run_model_s: float = 0.0
    search_model_s: float = 0.0
    optimal_model_s: float = 0.0


def sense(true: Maze, known: Maze, cell: Cell, sensing: Sensing) -> int:
    """Copy what the robot at ``cell`` senses from ``true`` into ``known``; returns the number
    of edges that changed."""
    changed = _sense_cell(true, known, cell)
    if sensing == "lidar":
        for d in DIRECTION_ORDER:
            c = cell
            for _ in range(LIDAR_CELLS):
                if true.wall(c, d) != OPEN:
                    break
                c = grid.step(c, d)
                changed += _sense_cell(true, known, c)
    elif sensing != "cell":
        raise ValueError(f"unknown sensing {sensing!r}: expected one of {SENSING_MODES}")
    return changed


def _sense_cell(true: Maze, known: Maze, cell: Cell) -> int:
    return known.copy_walls_from(true, cell)


def shortest_in(known: Maze, start: Cell, goals: Sequence[Cell], *,
                diagonal: bool = False) -> list[Cell] | None:
    """The shortest path "found" in a map, unknown walls open: the seed's BFS (the seed's
    definition, docs/seed.md#figures-reproduced), or with diagonal moves A* with sqrt(2)
    diagonals (the seed's FIFO search is not exact with those costs). ``mazebot explore`` and
    ``mazebot run`` both use this."""
    return grid.shortest_path(known, start, goals, diagonal=diagonal)


def explore(true: Maze, planner: Planner, *, sensing: Sensing = "cell",
            max_moves: int | None = None, task: Task = "reach",
            strategy: Strategy = "home", objective: Objective = "cells") -> ExploreResult:
    """Explore ``true`` from its start to its goals with ``planner``, one cell per move;
    ``task="competition"`` goes on through prove, return and the speed run
    (:mod:`.competition`)."""
    if task == "competition":
        return compete(true, planner, sensing=sensing, max_moves=max_moves, strategy=strategy,
                       objective=objective)
    if task != "reach":
        raise ValueError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
    goals = tuple(true.goals)
    goal_set = set(goals)
    known = true.unknown_copy()
    limit = max_moves if max_moves is not None else 4 * true.width * true.height + 16
    truth = Grid.from_maze(true, diagonal=planner.diagonal)
    cell = true.start
    sense(true, known, cell, sensing)
    traversed = [cell]
    plans: list[list[Cell]] = []
    status = "move_limit"
    for _ in range(limit + 1):
        if cell in goal_set:
            status = "reached"
            break
        if len(traversed) - 1 >= limit:
            break
        with planner_faults(planner):
            path = planner.plan(known, cell, goals)
        if path is None:
            status = "no_path"
            break
        plans.append(path)
        nxt = path[1]
        if truth.cost(cell, nxt) == float("inf"):
            # Cannot happen with a correct planner: the robot's own cell is always sensed.
            raise MazebotError(f"planner {planner.name} moved {cell} -> {nxt} through a wall")
        cell = nxt
        traversed.append(cell)
        sense(true, known, cell, sensing)
    return _result(true, known, planner, sensing, status, traversed, plans,
                   diagonal=planner.diagonal)


@contextlib.contextmanager
def planner_faults(planner: Planner) -> Iterator[None]:
    """A planner that raises (a bug in it, a plugin's, say) becomes a
    :class:`PlannerFailed` naming the planner and its exception; the traceback stays on
    the exception's cause. Mazebot's own errors pass as they are."""
    try:
        yield
    except MazebotError:
        raise
    except Exception as e:  # noqa: BLE001 - any bug in a planner: named, never hidden
        raise PlannerFailed(f"planner {planner.name} raised {type(e).__name__}: {e}") from e


class PlannerFailed(MazebotError):
    """A planner raised while planning: a bug in it."""


def explore_maze(true: Maze, planner: Planner, *, sensing: Sensing = "cell",
                 max_moves: int | None = None, task: Task = "reach",
                 plans: bool = False, objective: Objective = "cells") -> ExploreResult:
    """:func:`explore` as ``mazebot explore`` and :func:`mazebot.explore` report it: every
    plan made kept only with ``plans`` (there is one per move)."""
    result = explore(true, planner, sensing=sensing, max_moves=max_moves, task=task,
                     objective=objective)
    return result if plans else msgspec.structs.replace(result, plans=[])


def compete(true: Maze, planner: Planner, *, sensing: Sensing = "cell",
            max_moves: int | None = None, strategy: Strategy = "home",
            objective: Objective = "cells") -> ExploreResult:
    """A competition run on the grid: search, prove, return, speed run, one cell per move
    (the robot senses in every phase)."""
    goals = tuple(true.goals)
    known = true.unknown_copy()
    limit = max_moves if max_moves is not None else 16 * true.width * true.height + 16
    truth = Grid.from_maze(true, diagonal=True)
    comp = Competition(planner, start=true.start, goals=goals, strategy=strategy,
                       sight=LIDAR_CELLS if sensing == "lidar" and strategy == "home" else 0,
                       objective=objective)
    cell = true.start
    sense(true, known, cell, sensing)
    traversed = [cell]
    plans: list[list[Cell]] = []
    moves = {p: 0 for p in PHASES}
    driven: dict[str, list[Cell]] = {p: [] for p in PHASES}
    status = "move_limit"
    for _ in range(limit + 1):
        comp.arrive(known, cell)
        if comp.done:
            status = "reached"
            break
        if len(traversed) - 1 >= limit:
            break
        with planner_faults(planner):
            path = comp.plan(known, cell)
        if path is None:
            status = "no_path"
            break
        if len(path) < 2:
            raise MazebotError(f"planner {planner.name} gave no move from {cell} in phase "
                               f"{comp.phase}")
        plans.append(path)
        nxt = path[1]
        if truth.cost(cell, nxt) == float("inf"):
            raise MazebotError(f"planner {planner.name} moved {cell} -> {nxt} through a wall")
        moves[comp.phase] += 1
        driven[comp.phase] += [cell, nxt] if not driven[comp.phase] else [nxt]
        cell = nxt
        traversed.append(cell)
        sense(true, known, cell, sensing)
    sp = comp.speed_path
    model = {p: round(path_s(driven[p], LIMITS), 3) for p in PHASES}
    # The cells proof and optimum are on 4-moves whatever the planner's moves; the time
    # proof on the speed run's moves.
    proven = (comp.proof.proven if objective == "time" and comp.proof is not None else
              prove_state(known, true.start, goals).proven)
    return _result(true, known, planner, sensing, status, traversed, plans, diagonal=False,
                   task="competition", proven=proven,
                   speed_path=sp, speed_moves=max(len(sp) - 1, 0),
                   speed_distance_cells=round(path_cost(sp), 6) if sp else 0.0,
                   phases={p: {"moves": n, "model_s": model[p]} for p, n in moves.items()},
                   objective=objective,
                   speed_run_model_s=round(path_s(sp, LIMITS), 3) if sp else 0.0,
                   search_model_s=round(sum(model[p] for p in PHASES[:3]), 3),
                   optimal_model_s=round(fastest(true, true.start, goals, LIMITS,
                                                 diagonal=planner.diagonal).time_s, 3))


def _result(true: Maze, known: Maze, planner: Planner, sensing: Sensing, status: str,
            traversed: list[Cell], plans: list[list[Cell]], *, diagonal: bool,
            **task_fields: Any) -> ExploreResult:
    """What a run did: its traversal and plans, the shortest path in the map it ended with
    and the true optimum (both with ``diagonal`` moves or not), and the task's own fields."""
    goals = tuple(true.goals)
    shortest = shortest_in(known, true.start, goals, diagonal=diagonal) or []
    optimal = shortest_in(true, true.start, goals, diagonal=diagonal)
    return ExploreResult(
        planner=planner.name, sensing=sensing, diagonal=planner.diagonal,
        reached=status == "reached", status=status, traversed=traversed,
        moves=len(traversed) - 1, distance_cells=round(path_cost(traversed), 6),
        shortest=shortest, shortest_moves=max(len(shortest) - 1, 0),
        optimal_moves=len(optimal) - 1 if optimal else None,
        first_plan=plans[0] if plans else [], plans=plans, known_edges=known.known_count(),
        **task_fields)


def _cells(cells: Sequence[Cell]) -> str:
    return " ".join(f"({x},{y})" for x, y in cells)


def report(r: ExploreResult) -> str:
    """The human-readable summary ``mazebot explore`` prints."""
    lines = [f"planner {r.planner}, sensing {r.sensing}"
             + (", diagonal moves" if r.diagonal else "")]
    if r.first_plan:
        lines.append(f"first tentative plan: {_cells(r.first_plan)}")
    lines.append(f"traversed: {_cells(r.traversed)}")
    lines.append(f"moves: {r.moves}" + (f" (distance {r.distance_cells:g} cells)"
                                        if r.diagonal else ""))
    if r.status == "reached":
        lines.append(f"goal reached at {r.traversed[-1]}")
    elif r.status == "no_path":
        lines.append(f"no path: every route from {r.traversed[-1]} to the goal is walled off "
                     f"(the queue ran empty after {r.moves} moves)")
    else:
        lines.append(f"gave up: move limit reached after {r.moves} moves")
    if r.shortest:
        lines.append(f"shortest path found: {_cells(r.shortest)}, {r.shortest_moves} moves "
                     "(in the final map, its unknown walls open)")
    lines.append("optimal (whole maze known): " + (f"{r.optimal_moves} moves"
                                                   if r.optimal_moves is not None else "none"))
    if r.task == "competition":
        lines.append("phases: " + ", ".join(f"{p} {int(v['moves'])} moves"
                                            for p, v in r.phases.items()))
        lines.append(f"proven: {'yes' if r.proven else 'no'}")
        if r.speed_path:
            lines.append(f"speed run: {_cells(r.speed_path)}, {r.speed_moves} moves"
                         + (f" ({r.speed_distance_cells:g} cells)" if r.diagonal else ""))
    return "\n".join(lines)


def check_explore_size(maze: Maze, *, max_side: int, source: str) -> None:
    """Refuse a maze above ``max_side`` cells a side, naming ``source`` and the limit."""
    if maze.width > max_side or maze.height > max_side:
        raise ConfigError(f"{source}: a {maze.width}x{maze.height} maze is above explore's "
                          f"limit of {max_side}x{max_side} cells (--max-size N raises it)")


def main(args: argparse.Namespace) -> int:
    if args.max_size < 1:
        raise ConfigError(f"--max-size: expected a number of cells >= 1, got {args.max_size}")
    maze = load_maze(maze_file(args.maze) if args.maze is not None else None,
                     check_reachable=False)
    check_explore_size(maze, max_side=args.max_size, source=f"--maze {maze.source}")
    planner = make_planner(args.planner, diagonal=args.diagonal)
    result = explore_maze(maze, planner, sensing=args.sensing, max_moves=args.max_moves,
                          task=args.task, plans=args.plans, objective=args.objective)
    if args.json:
        # The result as mazebot.explore() returns it, field for field.
        print(msgspec.json.encode(result).decode())
    else:
        print(report(result))
    return exit_code(maze, unreachable=result.optimal_moves is None, done=result.reached,
                     why=f"goal not reached ({result.status})")


def exit_code(maze: Maze, *, unreachable: bool, done: bool, why: str) -> int:
    """``mazebot explore``'s exit: 1 with the one line for an unreachable goal (every
    command's, docs/lifecycle.md), 1 with ``why`` when the task was not done, else 0."""
    if unreachable:
        print(no_path_line("explore", maze.source or maze.name), file=sys.stderr)
        return 1
    if not done:
        print(f"mazebot explore: {why}", file=sys.stderr)
        return 1
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot explore", description=__doc__.split("\n\n")[0])
    p.add_argument("--maze", default=None,
                   help="maze file (ASCII, mms num or .maz) or a shipped maze's name "
                        "(seed); default the seed maze")
    p.add_argument("--planner", default="seed",
                   help="a planner name: " + ", ".join(planner_names())
                        + " or one a plugin registers (docs/planners.md)")
    p.add_argument("--task", choices=TASKS, default="reach",
                   help="reach: stop at the goal (default); competition: search, prove the "
                        "shortest path, return to the start, speed run")
    p.add_argument("--objective", choices=OBJECTIVES, default="cells", help=OBJECTIVE_HELP)
    p.add_argument("--sensing", choices=SENSING_MODES, default="cell",
                   help="cell: the walls of the robot's cell (the seed's, default); lidar: "
                        "also those a LIDAR sees down open corridors, 3 cells")
    p.add_argument("--diagonal", action="store_true",
                   help="allow diagonal moves through known-open cells (cost sqrt 2)")
    p.add_argument("--max-moves", type=int, default=None,
                   help="give up after this many moves (default 4 * cells + 16)")
    p.add_argument("--max-size", type=int, default=MAX_EXPLORE_SIDE, metavar="N",
                   help=f"refuse a maze wider or taller than N cells (default "
                        f"{MAX_EXPLORE_SIDE}: its exploration ends within about 30 s; "
                        "128x128 takes minutes)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plans", action="store_true",
                   help="with --json, also every plan made (one per move)")
    return p

