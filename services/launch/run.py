"""``mazebot run``: the main job, and :func:`run_stack`, the one function every run goes
through (``mazebot run``, :func:`mazebot.run`, the benchmarks and the tests).

Start the stack (processes under supervisord, or threads on the in-memory bus), show progress
while the robot explores, wait for goal reached / no path / collision / timeout, stop
everything cleanly, then summarise from the recording: ``run.mcap``, ``summary.json``,
``run.png``. The result is a :class:`~.result.RunResult`; a run a service failed raises
:class:`~.result.RunFailed`.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
from datetime import datetime
from pathlib import Path

import msgspec

from mazebot.common.bus import Interrupted, StopFlag, configure_logging
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.mazeio import check_maze_path, maze_file
from mazebot.common.sensing import SENSING_MODES
from mazebot.services.planner.competition import OBJECTIVE_HELP, OBJECTIVES
from mazebot.services.planner.fleet import add_fleet_args

from .config import (
    StackConfig,
    awaiting_the_monitor,
    check_view,
    load_stack_config,
    stack_config,
    waiting_for_the_view,
)
from .monitor import StackRun, gaps_line
from .preflight import check_listen_free, check_maze, check_seconds
from .result import BUS_NAMES, RECORD_MODES, BusName, Record, RunFailed, RunResult
from .summary import competition_lines, recordings

log = logging.getLogger("mazebot.run")

EXIT_REACHED, EXIT_FAILED, EXIT_ERROR = 0, 1, 2


def without_recorder(cfg: StackConfig) -> StackConfig:
    """``cfg`` with no recorder. The run monitor is then the only one to keep what happens,
    so the simulator waits for it as it would for the recorder."""
    return awaiting_the_monitor(msgspec.structs.replace(
        cfg, services=[s for s in cfg.services if s != "recorder"],
        await_services=[s for s in cfg.await_services if s != "recorder"]))


def check_options(*, record: str, bus: str) -> None:
    """Refuse a ``record`` or ``bus`` that is not one of its values (a ConfigError)."""
    if record not in RECORD_MODES:
        raise ConfigError(f"record: {record!r} is not one of {', '.join(RECORD_MODES)}")
    if bus not in BUS_NAMES:
        raise ConfigError(f"bus: {bus!r} is not one of {', '.join(BUS_NAMES)}")


def run_stack(cfg: StackConfig, out: Path | None = None, *, bus: BusName = "zenoh",
              config_dir: Path | None = None, record: Record = "full", figures: bool = True,
              progress: bool = False, stop: StopFlag | None = None) -> RunResult:
    """One run of the stack ``cfg``: ``bus`` "zenoh" (processes under supervisord, through a
    router) or "memory" (the whole pipeline in this process, the same run tick for tick).

    ``record``: "full" (``run.mcap``, ``summary.json`` and, with ``figures``, ``run.png`` and
    ``pid.png`` in ``out``), "summary" (no recorder; ``summary.json`` and ``run.png``) or
    "none" (nothing written; the result only). ``out`` None: a new ``runs/<time>`` folder,
    or, when ``record`` is "none", a temporary one removed afterwards (kept when a service
    failed: :attr:`RunFailed.log` is in it).

    Returns the result whatever the outcome (``reached`` says whether the goal was); raises
    :class:`RunFailed` when a service failed, and
    :class:`~mazebot.common.errors.MazebotError` for a bad configuration or a stack that
    could not start (``LaunchError``).
    """
    check_options(record=record, bus=bus)
    check_view(cfg)  # a live view that cannot serve fails here, before the run folder
    if record != "full":
        cfg = without_recorder(cfg)
    scratch: Path | None = None
    if out is None and record == "none":
        scratch = Path(tempfile.mkdtemp(prefix="mazebot-run-"))
        out = scratch / "run"
    keep = False  # a failed run's scratch folder stays when its logs say why
    try:
        stack = StackRun(cfg, out_dir(out), bus=bus, config_dir=config_dir, record=record,
                         quiet=not progress)
        if progress:
            print(f"mazebot run: maze {stack.maze.name} ({stack.maze.width}x"
                  f"{stack.maze.height}), planner {cfg.planner}"
                  f"{' +diagonal' if cfg.diagonal else ''}, sensing {cfg.sensing}, "
                  f"{cfg.mode}, {bus} bus, task {cfg.task}; output {stack.out}", flush=True)
        try:
            stack.start()  # LaunchError (a MazebotError) when the stack cannot start
            endpoint = stack.launcher.endpoint
            if progress and endpoint:
                secrets = stack.out / "secrets" if not cfg.secrets else Path(cfg.secrets)
                print(f"  router {endpoint}; to watch: mazebot topic list --connect "
                      f"{endpoint} --credentials {secrets}", flush=True)
                # A view program says these in its log (a view thread on the run's console).
                if cfg.view_wait_for_client:
                    print("  live view: waiting for a Foxglove client to subscribe; the run "
                          "starts then", flush=True)
            outcome = stack.watch(stop)
            if progress and endpoint and cfg.view_linger_s:
                print(f"  live view: the run has ended; it stays up {cfg.view_linger_s:g} s "
                      "more", flush=True)
        finally:
            stack.stop()
        result = stack.finish(figures=figures)
        failure = stack.progress.failure
        if outcome == "failed":
            keep = bool(failure and failure.log)
            raise RunFailed(f"a service failed: {stack.progress.message}",
                            service=failure.service if failure else "",
                            reason=failure.reason if failure else stack.progress.message,
                            log=failure.log if failure else "", result=result)
        return result
    finally:
        if scratch is not None and not keep:
            shutil.rmtree(scratch, ignore_errors=True)


def report(result: RunResult) -> str:
    """The lines ``mazebot run`` prints at the end of a run."""
    s = result
    lines = [f"\n{s.outcome}: {s.message}",
             "  traversed   " + f"{s.moves} moves: "
             + " ".join(f"({x},{y})" for x, y in s.traversed),
             f"  shortest    {s.shortest_moves} moves found, in the final map with its "
             "unknown walls open (optimal with the maze known: "
             f"{s.optimal_moves if s.optimal_moves is not None else 'none'})",
             f"  collisions  {s.collisions}; cross-track mean {s.cross_track_mean_m:.3f} m, "
             f"max {s.cross_track_max_m:.3f} m; {s.time_per_cell_mean_s:.1f} s per cell",
             f"  time        {s.sim_time_s:.1f} s simulated in {s.wall_time_s:.1f} s wall "
             f"({s.realtime_factor:.1f}x real time, startup included)"]
    if s.task == "competition":
        lines.append(competition_lines(s.as_dict()))
    if s.out:
        # Every recording (a restarted recorder writes run.1.mcap, ...), then the rest.
        names = [p.name for p in recordings(Path(s.out))] if s.record == "full" else []
        names += ["summary.json"]
        # The figures that are there: --no-figures, or a figure that could not be written.
        names += [n for n in ("run.png", "pid.png") if (Path(s.out) / n).is_file()]
        lines.append(f"  wrote       {Path(s.out) / names[0]}"
                     + "".join(f", {n}" for n in names[1:]))
    if s.restarts:
        lines.append("  restarts    " + ", ".join(f"{n} {k}" for n, k in s.restarts.items())
                     + " (died and started again by the crash guard)")
    gaps = gaps_line(s)
    if gaps:
        lines.append(gaps)
    return "\n".join(lines)


def run(cfg: StackConfig, out: Path | None, *, bus: BusName = "zenoh",
        config_dir: Path | None = None, record: Record = "full", figures: bool = True) -> int:
    """``mazebot run``'s job: :func:`run_stack` with progress lines and the end-of-run
    lines; the exit code."""
    stop = StopFlag().install()
    try:
        result = run_stack(cfg, out, bus=bus, config_dir=config_dir, record=record,
                           figures=figures, progress=True, stop=stop)
    except Interrupted:
        print("mazebot run: interrupted while starting; everything started is stopped",
              file=sys.stderr)
        return EXIT_FAILED
    except RunFailed as e:
        if e.result is not None:
            print(report(e.result))
        print(f"mazebot run: goal not reached: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(report(result))
    if result.reached:
        return EXIT_REACHED
    if result.optimal_moves is None:
        from mazebot.common.mazeio import no_path_line

        print(no_path_line("run", result.maze_path or result.maze), file=sys.stderr)
        return EXIT_FAILED
    why = {"no_path": "no path to the goal", "collision": "the robot hit a wall",
           "timeout": "timed out"}.get(result.outcome, result.outcome)
    print(f"mazebot run: goal not reached: {why}", file=sys.stderr)
    return EXIT_FAILED


def out_dir(requested: Path | None) -> Path:
    """The run folder: ``requested``, which must not hold an earlier run's recording (its
    summary would mix the two), or a new ``runs/<time>`` folder."""
    if requested is not None:
        old = sorted(requested.glob("run*.mcap")) if requested.is_dir() else []
        if old:
            raise MazebotError(f"--out {requested}: holds an earlier run ({old[0].name}); "
                               "choose another folder or remove it")
        return requested
    base = Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
        for n in range(1, 10_000):
            out = base if n == 1 else base.with_name(f"{base.name}-{n}")
            try:
                # Made, not looked for: of runs started in the same second each gets its own.
                out.mkdir()
                return out
            except FileExistsError:
                continue
    except OSError as e:
        raise MazebotError(f"cannot create a run folder in {base.parent}: {e.strerror}") from e
    raise MazebotError(f"no free run folder name for {base}")


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot run", description=__doc__)
    p.add_argument("--config", type=Path, default=None, help="stack TOML (deploy/stack.toml)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder: its files override the shipped deploy/ files one by "
                        "one; the services get theirs from it")
    p.add_argument("--maze", default=None,
                   help="maze file, or a shipped maze's name (default: seed)")
    from mazebot.services.planner.registry import planner_names

    p.add_argument("--planner", default=None,
                   help="a planner: " + ", ".join(planner_names())
                        + " (built-in and installed plugins; default the stack's, seed)")
    p.add_argument("--diagonal", action="store_true", default=None,
                   help="allow diagonal moves through known-open cells (cost sqrt 2)")
    p.add_argument("--task", choices=("reach", "competition", "map"), default=None,
                   help="reach: stop at the goal (default); competition: search, prove the "
                        "shortest path, return to the start, speed run; map (a fleet only): "
                        "every edge reachable from the start known")
    add_fleet_args(p, robots_help="a fleet of N robots in one world, sharing one map "
                                  "(docs/fleet.md; default task map, planner dstar, sensing "
                                  "lidar)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None, help=OBJECTIVE_HELP)
    p.add_argument("--sensing", choices=SENSING_MODES, default=None,
                   help="cell: the walls of the robot's cell (the seed's); lidar: also "
                        "those the scan sees down open corridors (default the stack's, cell)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                   help="lockstep: the simulator steps when every service has answered "
                        "(deterministic, as fast as the pipeline; default); realtime: on "
                        "the wall clock")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit, seconds")
    p.add_argument("--router", default=None,
                   help="router endpoint for this run (default: a free loopback port)")
    p.add_argument("--keep-going", action="store_true",
                   help="do not stop at the first collision")
    p.add_argument("--bus", choices=("zenoh", "memory"), default=None,
                   help="zenoh: every service a process under supervisord, through a router "
                        "(default); memory: the whole pipeline in this process, same results")
    p.add_argument("--view", action="store_true",
                   help="also serve the run live to Foxglove (ws://127.0.0.1:8765, see "
                        "mazebot view --help)")
    p.add_argument("--view-port", type=int, default=None, metavar="N",
                   help="the live view's port (implies --view)")
    p.add_argument("--wait-for-client", action="store_true",
                   help="the first tick waits until a Foxglove client has subscribed to the "
                        "live view, so it sees the whole run (implies --view)")
    p.add_argument("--linger", type=float, default=None, metavar="S",
                   help="the live view stays up S seconds after the run's end (implies "
                        "--view)")
    p.add_argument("--record", choices=RECORD_MODES, default="full",
                   help="full: run.mcap, summary.json and figures (default); summary: no "
                        "recorder, summary.json and run.png; none: write nothing")
    p.add_argument("--no-figures", action="store_true",
                   help="no run.png or pid.png (summary.json and run.mcap as --record says)")
    p.add_argument("--log-level", default="WARNING")
    a = p.parse_args(argv)
    configure_logging(a.log_level)
    try:
        if a.robots is not None or a.starts is not None:
            return _fleet(a)
        if a.task == "map":
            raise MazebotError("--task map: a fleet's task (give --robots N)")
        a.bus = a.bus or "zenoh"
        base = load_stack_config(a.config, config_dir=a.config_dir)
        if a.maze is not None:
            # A file, or a shipped maze's name; "no such file", or why it cannot be opened.
            a.maze = str(check_maze_path(maze_file(a.maze), what="--maze"))
        services = None
        if a.view or a.view_port is not None or a.wait_for_client or a.linger is not None:
            services = [*base.services, *(["view"] if "view" not in base.services else [])]
        if a.router is not None and a.bus == "zenoh" and "router" in base.services:
            check_listen_free(a.router, what="--router")
        if a.timeout is not None:
            check_seconds(a.timeout, what="--timeout")
        from mazebot.services.planner.registry import PLANNERS

        if a.planner is not None and a.planner not in PLANNERS:
            raise MazebotError(f"--planner: unknown planner {a.planner!r}; known: "
                               f"{', '.join(PLANNERS)}")
        if a.maze is not None:
            check_maze(Path(a.maze), what="--maze")
        cfg = stack_config(base, maze=a.maze, planner=a.planner, diagonal=a.diagonal,
                           task=a.task, sensing=a.sensing, mode=a.mode, timeout_s=a.timeout,
                           objective=a.objective,
                           router=a.router or "auto",
                           stop_on_collision=False if a.keep_going else None,
                           services=services, view_port=a.view_port, view_linger_s=a.linger)
        if a.wait_for_client:
            cfg = waiting_for_the_view(cfg)
        return run(cfg, a.out, bus=a.bus, config_dir=a.config_dir, record=a.record,
                   figures=not a.no_figures)
    except MazebotError as e:
        print(f"mazebot run: error: {e}", file=sys.stderr)
        return EXIT_ERROR


def _fleet(a: argparse.Namespace) -> int:
    """``mazebot run --robots N``: a fleet in physics (services.launch.fleetrun)."""
    from mazebot.common.mazeio import load_maze
    from mazebot.services.planner.fleet import parse_starts
    from mazebot.services.planner.registry import PLANNERS

    from .fleetresult import report_fleet
    from .fleetrun import run_fleet

    unsupported = [flag for flag, given in (
        ("--view", a.view or a.view_port is not None or a.wait_for_client
         or a.linger is not None), ("--diagonal", a.diagonal), ("--objective", a.objective),
        ("--mode", a.mode), ("--router", a.router), ("--keep-going", a.keep_going)) if given]
    if unsupported:
        raise MazebotError(f"--robots: {', '.join(unsupported)} not supported for a fleet "
                           "yet")
    planner = a.planner or "dstar"
    if planner not in PLANNERS:
        raise MazebotError(f"--planner: unknown planner {planner!r}; known: "
                           f"{', '.join(PLANNERS)}")
    maze = load_maze(str(check_maze_path(maze_file(a.maze or "seed"), what="--maze")))
    starts = parse_starts(a.starts, maze=maze) if a.starts is not None else None
    robots = a.robots if a.robots is not None else len(starts or ())
    if a.timeout is not None:
        check_seconds(a.timeout, what="--timeout")
    bus: BusName = "memory" if a.bus == "memory" else "zenoh"
    if bus == "zenoh" and a.record == "none":
        raise MazebotError("--record none: a fleet through zenoh keeps its programs' logs "
                           "and results in a run folder (use --record summary)")
    out = None if a.record == "none" else out_dir(a.out)
    base = load_stack_config(a.config, config_dir=a.config_dir)
    result = run_fleet(maze, robots=robots, planner=planner, sensing=a.sensing or "lidar",
                       task=a.task or "map", starts=starts, cfg=base, out=out,
                       timeout_s=a.timeout or base.timeout_s, figures=not a.no_figures,
                       record=a.record, bus=bus)
    print(report_fleet(result, maze=maze.name))
    if out is not None:
        print(f"summary: {out / 'summary.json'}")
    return 0 if result.done else 1


__all__ = ["run", "run_stack", "check_options", "report", "cli", "out_dir"]
