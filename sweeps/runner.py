"""One run of a sweep, on whichever worker takes it: :func:`run_one` turns a
:class:`~.spec.RunSpec` into a :class:`Row`, and never raises for what the run did (a planner
that raises, a maze with no path, a timeout): that is a row with its error text."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any, Literal

import msgspec

from mazebot.common.maze import Maze
from mazebot.services.planner.competition import Task

from .spec import Level, MazeRef, RunSpec

Status = Literal["ok", "failed"]

#: The fields that say how and where a run went, not what it did: two executors give rows
#: equal but for these.
TIMING_FIELDS = ("wall_s", "realtime_factor", "stepping_factor", "executor", "host")


class Row(msgspec.Struct, frozen=True, kw_only=True):
    """One run of a sweep: what ran (with the provenance of the maze and the planner), how
    it ended, its figures, and how it went. ``results.jsonl`` holds one per line."""

    key: str
    #: "failed": the run could not be done (``error`` says why); "ok": it ran to an outcome
    status: Status
    error: str = ""
    # --- what ran --------------------------------------------------------------------------
    maze: str
    maze_path: str
    maze_sha256: str
    maze_seed: int | None
    maze_braid: float | None
    width: int
    height: int
    #: moves of the shortest path with the whole maze known (None: the goal is unreachable)
    optimal_moves: int | None
    planner: str
    planner_dist: str
    planner_version: str
    sensing: str
    task: str
    #: competition: the proof strategy ("" for reach)
    strategy: str
    diagonal: bool
    level: Level
    bus: str
    repeat: int
    #: robots exploring together (1: the single explorer, unless the task is "map")
    robots: int = 1
    # --- how it ended ----------------------------------------------------------------------
    #: reached, no_path, move_limit (grid), collision, timeout (physics), failed
    outcome: str
    reached: bool = False
    #: competition: the shortest path was proven (None: a reach run)
    proven: bool | None = None
    moves: int = 0
    #: moves / optimal moves (None without an optimum)
    moves_ratio: float | None = None
    #: competition: moves per phase, and search + prove + return over the optimum
    search_moves: int | None = None
    prove_moves: int | None = None
    return_moves: int | None = None
    speed_moves: int | None = None
    explore_ratio: float | None = None
    #: competition: what the proof optimised, and the model times
    #: (docs/planners.md#the-time-model): the speed path's, search + prove + return's, the
    #: time-optimal path's with the maze known
    objective: str | None = None
    speed_run_model_s: float | None = None
    search_model_s: float | None = None
    optimal_model_s: float | None = None
    #: physics: simulated seconds, collisions, the speed run's simulated seconds
    sim_time_s: float | None = None
    collisions: int | None = None
    speed_run_s: float | None = None
    #: a fleet (robots > 1, or the task "map"): rounds until done (one move or wait of
    #: every robot), head-on meetings resolved, robot contacts (0), map conflicts
    rounds: int | None = None
    head_on: int | None = None
    robot_contacts: int | None = None
    conflicts: int | None = None
    #: physics with a record mode: the run's folder, in the sweep's folder (``runs/...``)
    out: str = ""
    # --- how it went (TIMING_FIELDS) -------------------------------------------------------
    mazebot_version: str
    git_commit: str
    executor: str = ""
    host: str = ""
    wall_s: float = 0.0
    realtime_factor: float | None = None
    #: physics: simulated seconds per wall second while the simulator stepped (start-up
    #: left out), to compare with ``mazebot bench sim``'s
    stepping_factor: float | None = None

    def comparable(self) -> dict[str, Any]:
        """The row without its timing fields: equal for the same key on any executor."""
        d: dict[str, Any] = msgspec.to_builtins(self)
        for f in TIMING_FIELDS:
            d.pop(f, None)
        return d


@functools.cache
def provenance() -> tuple[str, str]:
    """mazebot's version and, run from a git checkout, its commit (``+dirty`` with changes
    not committed); "" when not a checkout. Once per process."""
    from mazebot import __version__

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return __version__, ""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10, check=True)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return __version__, ""
    return __version__, head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


@functools.cache
def _distribution(planner: str) -> tuple[str, str]:
    """:func:`planner_distribution`, once per planner and process (it reads every installed
    distribution's entry points)."""
    from mazebot.services.planner.registry import planner_distribution

    return planner_distribution(planner)


@functools.lru_cache(maxsize=8)
def _maze(ref: MazeRef) -> Maze:
    """The run's maze, made once for the runs of one maze that follow each other on a
    worker (the run list goes maze by maze: every planner and setting of one maze)."""
    return ref.load()


def what_ran(run: RunSpec, *, executor: str) -> dict[str, Any]:
    """A row's fields of what ran and where: the maze's and the planner's provenance, the
    run's settings, mazebot's version and commit, the executor and host."""
    version, commit = provenance()
    m = run.maze
    dist, dist_version = _distribution(run.planner)
    return dict(
        key=run.key, maze=m.name, maze_path=m.path, maze_sha256=m.sha256, maze_seed=m.seed,
        maze_braid=m.braid, width=m.width, height=m.height, planner=run.planner,
        planner_dist=dist, planner_version=dist_version, sensing=run.sensing, task=run.task,
        strategy=run.strategy if run.task == "competition" else "",
        diagonal=run.diagonal, level=run.level, bus=run.bus if run.level == "physics" else "",
        repeat=run.repeat, robots=run.robots, mazebot_version=version, git_commit=commit,
        executor=executor, host=platform.node())


def run_one(run: RunSpec, *, executor: str = "") -> Row:
    """Run ``run`` and return its row (a failed one for anything the run raised)."""
    t0 = time.perf_counter()
    base = what_ran(run, executor=executor)
    m = run.maze
    maze = None
    try:
        maze = _maze(m)
        figures = _grid(run, maze) if run.level == "grid" else _physics(run, maze)
    except Exception as e:  # noqa: BLE001 - whatever the run raised is its row's error
        return Row(status="failed", error=error_text(e),
                   optimal_moves=_optimal(maze, diagonal=run.diagonal),
                   outcome="failed", wall_s=round(time.perf_counter() - t0, 4), **base)
    moves, optimal = figures.get("moves", 0), figures.get("optimal_moves")
    if optimal:
        figures["moves_ratio"] = round(moves / optimal, 6)
        if run.task == "competition" and figures.get("search_moves") is not None:
            explored = sum(figures[f] or 0 for f in ("search_moves", "prove_moves",
                                                      "return_moves"))
            figures["explore_ratio"] = round(explored / optimal, 6)
    return Row(status="ok", wall_s=round(time.perf_counter() - t0, 4), **base, **figures)


def error_text(e: BaseException) -> str:
    """An exception as a row's one-line error: a mazebot error's own words, else its type
    and message."""
    from mazebot.common.errors import MazebotError

    text = str(e) if isinstance(e, MazebotError) else f"{type(e).__name__}: {e}"
    return " ".join(text.split())[:2000]


def _optimal(maze: Any, *, diagonal: bool) -> int | None:
    """A failed run's optimum, for its row (None: no maze, or no path)."""
    from mazebot.common.grid import shortest_path

    if maze is None:
        return None
    path = shortest_path(maze, maze.start, maze.goals, diagonal=diagonal, unknown_open=False)
    return len(path) - 1 if path else None


def _grid(run: RunSpec, maze: Any) -> dict[str, Any]:
    from mazebot.services.planner.explore import explore
    from mazebot.services.planner.registry import make_planner

    if run.robots > 1 or run.task == "map":
        return _fleet(run, maze)
    task: Task = "competition" if run.task == "competition" else "reach"
    r = explore(maze, make_planner(run.planner, diagonal=run.diagonal), sensing=run.sensing,
                task=task, strategy=run.strategy, objective=run.objective)
    out: dict[str, Any] = dict(outcome=r.status, reached=r.reached, moves=r.moves,
                               optimal_moves=r.optimal_moves)
    if run.task == "competition":
        phases = {p: int(v.get("moves", 0)) for p, v in r.phases.items()}
        out.update(proven=r.proven, search_moves=phases.get("search", 0),
                   prove_moves=phases.get("prove", 0), return_moves=phases.get("return", 0),
                   speed_moves=phases.get("speed_run", 0), objective=r.objective,
                   speed_run_model_s=r.speed_run_model_s, search_model_s=r.search_model_s,
                   optimal_model_s=r.optimal_model_s)
    return out


def _fleet(run: RunSpec, maze: Any) -> dict[str, Any]:
    from mazebot.services.planner.fleet import explore_fleet
    from mazebot.services.planner.registry import make_planner

    f = explore_fleet(maze, [make_planner(run.planner) for _ in range(run.robots)],
                      sensing=run.sensing, task=run.task)
    out: dict[str, Any] = dict(outcome="reached" if f.done else f.status, reached=f.done,
                               moves=f.moves, optimal_moves=f.optimal_moves, rounds=f.rounds,
                               head_on=f.head_on, robot_contacts=f.robot_contacts,
                               conflicts=f.conflicts)
    if run.task == "competition":
        out.update(proven=f.proven, speed_moves=f.speed_moves)
    return out


def _physics_fleet(run: RunSpec, maze: Any) -> dict[str, Any]:
    from mazebot.services.launch.fleetrun import run_fleet

    r = run_fleet(maze, robots=run.robots, planner=run.planner, sensing=run.sensing,
                  task=run.task, out=Path(run.out) if run.out else None, record=run.record,
                  figures=run.figures, bus=run.bus, timeout_s=run.timeout_s or 600.0)
    f = r.fleet
    out: dict[str, Any] = dict(
        outcome="reached" if r.done else r.status, reached=r.done, moves=f.moves,
        optimal_moves=f.optimal_moves, rounds=r.rounds, head_on=f.head_on,
        robot_contacts=r.robot_contacts, conflicts=r.conflicts,
        sim_time_s=round(r.sim_time_s, 3), collisions=r.collisions,
        realtime_factor=round(r.sim_time_s / r.wall_s, 3) if r.wall_s > 0 else None,
        out=str(Path(run.out).relative_to(Path(run.out).parents[1])) if run.out else "")
    if run.task == "competition":
        out.update(proven=f.proven, speed_moves=f.speed_moves)
    return out


def _physics(run: RunSpec, maze: Any) -> dict[str, Any]:
    import mazebot

    if run.out:
        os.makedirs(run.out, exist_ok=True)
    if run.robots > 1 or run.task == "map":
        return _physics_fleet(run, maze)
    task: Task = "competition" if run.task == "competition" else "reach"  # checked: no map
    r = mazebot.run(maze, planner=run.planner, sensing=run.sensing, task=task,
                    objective=run.objective,
                    diagonal=run.diagonal, bus=run.bus, record=run.record,
                    out=run.out or None, figures=run.figures, timeout_s=run.timeout_s)
    out: dict[str, Any] = dict(outcome=r.outcome, reached=r.reached, moves=r.moves,
                               optimal_moves=r.optimal_moves,
                               sim_time_s=round(r.sim_time_s, 3), collisions=r.collisions,
                               realtime_factor=round(r.realtime_factor, 3),
                               # where in the sweep folder (the same on every executor)
                               out=str(Path(r.out).relative_to(Path(run.out).parents[1]))
                               if r.out and run.out else "",
                               stepping_factor=(round(r.sim_time_s / r.stepping_wall_s, 3)
                                                if r.stepping_wall_s > 0 else None))
    if run.task == "competition":
        phases = r.phases or {}
        out.update(proven=r.proven, speed_run_s=r.speed_run_s, objective=r.objective,
                   speed_run_model_s=r.speed_run_model_s, search_model_s=r.search_model_s,
                   optimal_model_s=r.optimal_model_s,
                   **{f"{p}_moves": (phases[p].moves if p in phases else 0)
                      for p in ("search", "prove", "return")},
                   speed_moves=phases["speed_run"].moves if "speed_run" in phases else 0)
    return out
