"""The public functions of :mod:`mazebot` (docs/api.md). The CLI's ``run`` and ``explore``
commands go through the same functions underneath (:func:`~mazebot.services.launch.run.
run_stack`, :func:`~mazebot.services.planner.explore.explore`).

Heavy modules (pybullet, matplotlib, zenoh) are imported when a function needs them, so
``import mazebot`` stays cheap for every service process that imports the package.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import msgspec

from mazebot.common.errors import ConfigError, MazeFormatError
from mazebot.common.maze import Maze
from mazebot.common.sensing import Sensing, check_sensing
from mazebot.services.launch.result import BusName, Record
from mazebot.services.planner.competition import OBJECTIVES, TASKS, Objective, Strategy, Task

if TYPE_CHECKING:
    from mazebot.common.topics import Topic
    from mazebot.services.launch.config import StackConfig
    from mazebot.services.launch.fleetresult import FleetRunResult
    from mazebot.services.launch.result import RunResult
    from mazebot.services.planner.base import Planner
    from mazebot.services.planner.explore import ExploreResult
    from mazebot.services.planner.fleet import FleetResult, FleetTask
    from mazebot.sweeps.engine import SweepResult
    from mazebot.sweeps.spec import Level

MazeLike = Maze | str | Path


def shipped_mazes() -> list[str]:
    """The names of the mazes that ship with mazebot (``"seed"``, ...)."""
    from mazebot.common.mazeio import shipped_maze_names

    return shipped_maze_names()


def load_maze(maze: MazeLike | None = None, *, check_reachable: bool = False) -> Maze:
    """A maze from a :class:`Maze` (returned as is), a file path (ASCII drawing, mms num or
    256-byte ``.maz``, detected from the content), the name of a shipped maze (``"seed"``,
    :func:`shipped_mazes`) or the text of a maze (any string with a line break). None is the
    seed maze.

    Raises :class:`~mazebot.common.errors.MazeFormatError` naming the file, line and column
    of what is wrong; with ``check_reachable``, also when no goal can be reached.
    """
    from mazebot.common import mazeio

    if isinstance(maze, Maze):
        if check_reachable:
            mazeio.check_goal_reachable(maze, filename=maze.source or maze.name)
        return maze
    if maze is None:
        return mazeio.load_maze(None, check_reachable=check_reachable)
    if isinstance(maze, str) and "\n" in maze:
        parsed = mazeio.parse_maze(maze.encode(), filename="<text>")
        if check_reachable:
            mazeio.check_goal_reachable(parsed, filename="<text>")
        return parsed
    path = mazeio.maze_file(maze)
    try:
        path.stat()
    except FileNotFoundError:
        raise MazeFormatError(f"no such maze file, and not a shipped maze "
                              f"({', '.join(shipped_mazes())})", file=str(maze)) from None
    except OSError:
        pass  # a symlink loop, a folder that cannot be searched: the reader says which
    return mazeio.load_maze(path, check_reachable=check_reachable)


def generate_maze(width: int, height: int, *, seed: int, braid: float = 0.0) -> Maze:
    """A random maze reproducible from ``seed``: a perfect maze (``braid`` 0, one path
    between any two cells) or, with ``braid`` in (0, 1], that fraction of its dead ends
    removed. Start (0, 0), goals the centre cells, 1 m cells."""
    from mazebot.common.mazegen import generate

    try:
        return generate(width, height, seed=seed, braid=braid)
    except ValueError as e:
        raise ConfigError(f"generate_maze: {e}") from e


def planners() -> list[str]:
    """The planner names :func:`run` and :func:`explore` accept: the built-in ones and those
    installed packages register (the ``mazebot.planners`` entry point)."""
    from mazebot.services.planner.registry import planner_names

    return planner_names()


def explore(maze: MazeLike | None = None, *, planner: str | Planner = "seed",
            sensing: Sensing = "cell", task: Task = "reach", diagonal: bool = False,
            max_moves: int | None = None, plans: bool = False,
            objective: Objective = "cells") -> ExploreResult:
    """Explore ``maze`` on the grid, without physics: sense, plan, move one cell, replan, as
    ``mazebot explore``. ``planner`` is a name (:func:`planners`) or a
    :class:`~mazebot.services.planner.base.Planner` instance (then ``diagonal`` is its own).
    ``plans``: keep every plan made (``ExploreResult.plans``; a large maze makes many).
    The result is what ``mazebot explore --json`` prints (``--plans`` for the plans).
    ``objective`` (competition): "cells" proves and drives the path of fewest cells, "time"
    the fastest in the time model (docs/planners.md#the-time-model)."""
    from mazebot.services.planner.base import Planner
    from mazebot.services.planner.explore import explore_maze
    from mazebot.services.planner.registry import make_planner

    check_sensing(sensing)
    if task not in TASKS:
        raise ConfigError(f"task: {task!r} is not one of {', '.join(TASKS)}")
    if objective not in OBJECTIVES:
        raise ConfigError(f"objective: {objective!r} is not one of {', '.join(OBJECTIVES)}")
    true = load_maze(maze)
    p = planner if isinstance(planner, Planner) else make_planner(planner, diagonal=diagonal)
    return explore_maze(true, p, sensing=sensing, max_moves=max_moves, task=task,
                        plans=plans, objective=objective)


def explore_fleet(maze: MazeLike | None = None, *, robots: int = 2, planner: str = "dstar",
                  sensing: Sensing = "lidar", task: FleetTask = "map",
                  starts: Iterable[tuple[int, int]] | None = None,
                  max_rounds: int | None = None) -> FleetResult:
    """``robots`` robots explore ``maze`` together on the grid, sharing one wall map, each
    with its own ``planner``, as ``mazebot explore --robots N`` (docs/fleet.md). ``task``:
    "reach" (any robot at the goal), "map" (every edge reachable from the start known) or
    "competition" (prove the shortest path with the shared map; the robot nearest the
    start runs it). ``starts``: one cell per robot (default the maze's start, then the
    cells nearest to it). The result counts rounds (one move or wait of every robot)."""
    from mazebot.services.planner.fleet import explore_fleet as fleet
    from mazebot.services.planner.fleet import start_cells
    from mazebot.services.planner.registry import make_planner

    check_sensing(sensing)
    true = load_maze(maze)
    cells = [(int(x), int(y)) for x, y in starts] if starts is not None else \
        start_cells(true, robots)
    return fleet(true, [make_planner(planner) for _ in range(robots)], sensing=sensing,
                 task=task, starts=cells, max_rounds=max_rounds)


def run_fleet(maze: MazeLike | None = None, *, robots: int = 2, planner: str = "dstar",
              sensing: Sensing = "lidar", task: FleetTask = "map",
              starts: Iterable[tuple[int, int]] | None = None, out: str | Path | None = None,
              record: Record = "full", figures: bool = True,
              timeout_s: float = 600.0) -> FleetRunResult:
    """``robots`` robots in one physics world, sharing one map, as ``mazebot run --robots
    N`` (docs/fleet.md): each robot's range detection and controller under its own
    namespace (``bot1/``, ...), one coordinator deciding each round's moves with
    reservations, on the in-memory bus. ``task`` as :func:`explore_fleet`'s. With ``out``,
    ``summary.json`` (the result), (``figures``) ``run.png`` and (``record`` "full") every
    robot's messages in one ``run.mcap`` are written there. The
    result has each robot's moves, distance, wall collisions and robot contacts, and the
    rounds as :func:`explore_fleet` reports them."""
    from mazebot.services.launch.fleetrun import run_fleet as fleet

    check_sensing(sensing)
    true = load_maze(maze)
    cells = [(int(x), int(y)) for x, y in starts] if starts is not None else None
    return fleet(true, robots=robots, planner=planner, sensing=sensing, task=task,
                 starts=cells, out=None if out is None else Path(out), figures=figures,
                 record=record, timeout_s=timeout_s)


def run(maze: MazeLike | None = None, *, planner: str | None = None,
        sensing: Sensing | None = None, task: Task | None = None,
        diagonal: bool | None = None, objective: Objective | None = None,
        bus: BusName = "memory", out: str | Path | None = None,
        record: Record = "full", figures: bool = True, progress: bool = False,
        timeout_s: float | None = None, config: StackConfig | str | Path | None = None,
        config_dir: str | Path | None = None) -> RunResult:
    """Run the whole stack on ``maze`` (a :class:`Maze`, a file, a shipped maze's name; None:
    the seed maze) in physics, as ``mazebot run``: the simulator, range detection, planner,
    controller (and recorder) on ``bus`` "memory" (threads of this process) or "zenoh"
    (processes under supervisord, through an authenticated router).

    ``planner``, ``sensing``, ``task``, ``diagonal`` and ``objective`` (competition: "cells"
    or "time") None take the stack config's values
    (``config``: a :class:`StackConfig` or a ``stack.toml``; default the shipped one: seed,
    cell, reach, no diagonals). ``record``: "full" writes ``run.mcap``, ``summary.json``
    and (``figures``) ``run.png`` and ``pid.png`` to ``out`` (default a new ``runs/<time>``
    folder); "summary" runs no recorder and writes ``summary.json`` and ``run.png``; "none"
    writes nothing. ``progress`` prints a line per cell, as the CLI.

    Returns the :class:`~mazebot.services.launch.result.RunResult` whatever the outcome
    (``reached``, ``outcome``); raises :class:`~mazebot.services.launch.result.RunFailed`
    when a service failed, and :class:`~mazebot.common.errors.MazebotError` subclasses for
    bad arguments or files.
    """
    from mazebot.services.launch.config import (
        StackConfig,
        check_view,
        load_stack_config,
        stack_config,
    )
    from mazebot.services.launch.run import check_options, out_dir, run_stack

    check_options(record=record, bus=bus)  # every argument is checked before a write
    folder = Path(config_dir) if config_dir is not None else None
    if isinstance(config, StackConfig):
        base = config
    else:
        base = load_stack_config(Path(config) if config is not None else None,
                                 config_dir=folder)
    if folder is not None:  # the programs take their files from it (--config-dir)
        base = msgspec.structs.replace(base, config_dir=str(folder.resolve()))
    true = load_maze(maze) if maze is not None else None
    # The services read the maze from a file: a given one as it is, else a copy (a
    # generated or edited maze has no file of its own), beside the run when it is kept.
    copied = true is not None and not (
        isinstance(maze, (str, Path)) and true.source and Path(true.source).is_file())
    with tempfile.TemporaryDirectory(prefix="mazebot-maze-") as scratch:
        maze_path: str | None = None
        if true is not None:
            maze_path = true.source if not copied else _save_copy(true, Path(scratch))
        cfg = stack_config(base, config_dir=folder, maze=maze_path, planner=planner,
                           sensing=sensing, task=task, diagonal=diagonal,
                           objective=objective, timeout_s=timeout_s, router="auto")
        check_view(cfg)  # a stack.toml's live view that cannot serve: before the run folder
        run_dir = out_dir(Path(out) if out is not None else None) if record != "none" else \
            (Path(out) if out is not None else None)
        if copied and run_dir is not None and true is not None:
            cfg = msgspec.structs.replace(cfg, maze=_save_copy(true, run_dir))
        result = run_stack(cfg, run_dir, bus=bus, config_dir=folder, record=record,
                           figures=figures, progress=progress)
    if copied and run_dir is None:
        # Its copy was in the scratch folder, now gone: the result names no file.
        result = msgspec.structs.replace(result, maze_path="")
    return result


def _save_copy(maze: Maze, folder: Path) -> str:
    """``maze`` written to ``folder`` as ``<name>.txt``; its path."""
    from mazebot.common.mazeio import save_maze

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{maze.name or 'maze'}.txt"
    save_maze(maze, path)
    return str(path)


class Message(NamedTuple):
    """One recorded message: its key, its log time (simulation ns) and the decoded struct
    (:mod:`mazebot.common.messages`)."""

    key: str
    log_time_ns: int
    message: msgspec.Struct


def read_recording(path: str | Path | Iterable[str | Path], *,
                   topics: Iterable[Topic] | None = None,
                   namespace: str | None = None) -> Iterator[Message]:
    """The messages of a recording (one MCAP file, or a run's several in order), decoded to
    their typed structs, in file order. ``topics``: the registry's topics to read
    (:mod:`mazebot.common.topics`; default every bus topic); ``namespace``: the robot's
    (default any). A payload that does not decode is logged, counted and skipped; a
    truncated file yields what it holds. Raises
    :class:`~mazebot.common.errors.BagError` for a file that is not a recording."""
    from mazebot.common import topics as T
    from mazebot.common.recording import iter_decoded

    sources = [path] if isinstance(path, (str, Path)) else list(path)
    chosen = tuple(T.TOPICS if topics is None else topics)
    for _topic, record, msg in iter_decoded(sources, namespace=namespace, topics=chosen):
        yield Message(record.topic, record.log_time_ns, msg)


def sweep(mazes: MazeLike | Iterable[str | Path] = (), *,
          generate: str | tuple[int, int] | None = None, seeds: str | Iterable[int] = (),
          braid: float = 0.0, planners: Iterable[str] = ("dstar",),
          sensing: Iterable[Sensing] = ("lidar",), tasks: Iterable[FleetTask] = ("reach",),
          diagonal: Iterable[bool] = (False,), level: Level = "grid",
          bus: BusName = "memory", repeat: int = 1, record: Record | None = None,
          figures: bool = False, timeout_s: float | None = None,
          out: str | Path | None = None, jobs: int | None = None, dask: object = None,
          resume: bool = False, fail_fast: bool = False, progress: str = "quiet",
          strategies: Iterable[Strategy] = ("home",),
          robots: Iterable[int] = (1,),
          objectives: Iterable[Objective] = ("cells",)) -> SweepResult:
    """Run every combination of ``mazes`` (files, folders, globs, shipped names) and
    generated mazes (``generate`` "16x16" with ``seeds`` "1-100" or a list, ``braid``) with
    ``planners``, ``sensing``, ``tasks``, ``diagonal`` settings and ``repeat``s, at
    ``level`` "grid" (the explorer) or "physics" (:func:`run` on ``bus``), as
    ``mazebot sweep`` (docs/sweeps.md).

    ``jobs`` local processes (None: the CPU count; 1: this process) or ``dask`` (a
    scheduler address, a ``distributed.Client`` or a cluster). Rows go to
    ``out/results.jsonl`` (default ``sweeps/<time>``) as runs finish, the tables at the end;
    ``resume`` skips the runs already there. A run that fails is a row with its error;
    ``fail_fast`` stops at the first. ``record`` (physics): "summary" by default.
    ``strategies``: the competition's proof strategies ("line": the reference mouse);
    ``robots``: fleet sizes (grid level; :func:`explore_fleet`); ``objectives``: the
    competition's ("cells", "time").
    Raises :class:`~mazebot.common.errors.ConfigError` for bad arguments, before any run.
    """
    from mazebot.sweeps.engine import run_sweep
    from mazebot.sweeps.spec import SweepSpec, parse_seeds, parse_size

    if isinstance(mazes, (str, Path)):
        maze_list = [str(mazes)]
    elif isinstance(mazes, Maze):
        raise ConfigError("sweep: give maze files, folders or globs (save a Maze with "
                          "save_maze), or generate=/seeds=")
    else:
        maze_list = [str(m) for m in mazes]
    size = parse_size(generate) if isinstance(generate, str) else generate
    seed_list = parse_seeds(seeds) if isinstance(seeds, str) else [int(s) for s in seeds]
    spec = SweepSpec(mazes=maze_list, generate=size, seeds=seed_list, braid=braid,
                     planners=list(planners), sensing=list(sensing), tasks=list(tasks),
                     diagonal=[bool(d) for d in diagonal], level=level, bus=bus,
                     repeat=repeat, record=record, figures=figures, timeout_s=timeout_s,
                     strategies=list(strategies), robots=[int(n) for n in robots],
                     objectives=list(objectives))
    return run_sweep(spec, out=Path(out) if out is not None else None, jobs=jobs, dask=dask,
                     resume=resume, fail_fast=fail_fast, progress=progress)
