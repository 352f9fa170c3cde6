"""``mazebot sweep``: planners over many mazes, on the grid or in physics, on every core or a
Dask cluster; a folder of results (docs/sweeps.md)."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from mazebot.common.errors import MazebotError
from mazebot.common.sensing import SENSING_MODES
from mazebot.services.launch.result import BUS_NAMES, RECORD_MODES
from mazebot.services.planner.fleet import FLEET_TASKS, MAX_ROBOTS

from .progress import PROGRESS_MODES
from .spec import LEVELS, STRATEGIES, SweepSpec, parse_seeds, parse_size


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _counts(text: str) -> list[int]:
    try:
        return [int(t) for t in _names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of numbers") from None


def parser() -> argparse.ArgumentParser:
    from mazebot.services.planner.registry import planner_names

    p = argparse.ArgumentParser(
        prog="mazebot sweep", description=__doc__.split("\n\n")[0],
        epilog="Every run is a row of OUT/results.jsonl as it finishes; results.csv, "
               "summary.md, summary.json and moves.png are written at the end. Exit 0 "
               "when the sweep ran (failed runs are rows), 1 when --fail-fast stopped it, "
               "2 for bad input, 130 when interrupted.")
    src = p.add_argument_group("mazes")
    src.add_argument("--mazes", nargs="+", default=[], metavar="PATH",
                     help="maze files (ASCII, mms num, .maz), folders (their maze files, "
                          "recursively) or globs (quote them); shipped names (seed) too")
    src.add_argument("--generate", type=parse_size_arg, default=None, metavar="WxH",
                     help="generated mazes of this size (with --seeds)")
    src.add_argument("--seeds", type=parse_seeds_arg, default=[], metavar="A-B,...",
                     help="the generator's seeds: 1-100, 3,5,8 or 1-10,20-25")
    src.add_argument("--braid", type=float, default=0.0,
                     help="fraction of dead ends removed from generated mazes (0: perfect)")
    what = p.add_argument_group("runs")
    what.add_argument("--planners", type=_names, default=["dstar"], metavar="A,B",
                      help="planners, comma-separated: " + ", ".join(planner_names())
                           + " or a plugin's (default dstar)")
    what.add_argument("--sensing", type=_names, default=["lidar"], metavar="MODES",
                      help=f"comma-separated of {', '.join(SENSING_MODES)} (default lidar)")
    what.add_argument("--task", type=_names, default=["reach"], metavar="TASKS",
                      help=f"comma-separated of {', '.join(FLEET_TASKS)} (default reach; map: "
                           "a fleet's, every reachable edge known)")
    what.add_argument("--robots", type=_counts, default=[1], metavar="N,M",
                      help=f"fleet sizes, comma-separated, 1 to {MAX_ROBOTS} (grid level: "
                           "robots sharing one map, docs/fleet.md; default 1)")
    what.add_argument("--strategy", type=_names, default=["home"], metavar="S",
                      help="competition: the proof strategies, comma-separated of "
                           f"{', '.join(STRATEGIES)} (home, the default: the edges that "
                           "could shorten the path, nearest first; line: the unknown edges "
                           "of one shortest free-space path, the reference mouse)")
    what.add_argument("--objective", type=_names, default=["cells"], metavar="O",
                      help="competition: the objectives, comma-separated of cells (default), "
                           "time (docs/planners.md#the-time-model)")
    what.add_argument("--diagonal", choices=["no", "yes", "both"], default="no",
                      help="diagonal moves through known-open cells: no (default), yes, or "
                           "both (each run twice)")
    what.add_argument("--level", choices=LEVELS, default="grid",
                      help="grid: the explorer, one cell per move, no physics (default); "
                           "physics: the whole stack")
    what.add_argument("--bus", choices=BUS_NAMES, default="memory",
                      help="physics: memory (threads of the worker, default) or zenoh "
                           "(processes under supervisord through a router)")
    what.add_argument("--repeat", type=int, default=1, help="runs per combination")
    what.add_argument("--record", choices=RECORD_MODES, default=None,
                      help="physics: full keeps each run's MCAP under OUT/runs/, summary "
                           "(default) its summary.json, none nothing")
    what.add_argument("--figures", action="store_true",
                      help="physics: also each run's run.png (off by default)")
    what.add_argument("--timeout", type=float, default=None, metavar="S",
                      help="physics: wall-time limit per run (default the stack's)")
    how = p.add_argument_group("execution")
    how.add_argument("--out", type=Path, default=None,
                     help="the sweep folder (default sweeps/<time>)")
    how.add_argument("--jobs", type=int, default=None,
                     help="local worker processes (default: the CPU count; 1: this process)")
    how.add_argument("--dask", default=None, metavar="tcp://HOST:8786",
                     help="run on this Dask scheduler's workers instead (pip install "
                          "'mazebot[cluster]'; workers: dask worker tcp://HOST:8786)")
    how.add_argument("--resume", action="store_true",
                     help="finish the sweep in --out: skip the runs its results.jsonl has")
    how.add_argument("--fail-fast", action="store_true",
                     help="stop at the first failed run and exit 1")
    how.add_argument("--progress", choices=PROGRESS_MODES, default="auto",
                     help="a bar on a terminal, lines every 5 s otherwise (auto)")
    how.add_argument("--no-figure", action="store_true", help="no moves.png")
    return p


def parse_size_arg(text: str) -> tuple[int, int]:
    try:
        return parse_size(text)
    except MazebotError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--generate: ")) from e


def parse_seeds_arg(text: str) -> list[int]:
    try:
        return parse_seeds(text)
    except MazebotError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--seeds: ")) from e


def cli(argv: list[str] | None = None) -> int:
    from .engine import INTERRUPTED, run_sweep

    a = parser().parse_args(argv)
    if a.resume and a.out is None:
        print("mazebot sweep: error: --resume needs --out (the folder of the sweep to "
              "finish)", file=sys.stderr)
        return 2
    # SIGTERM (timeout, a batch scheduler, a supervisor) stops as Ctrl-C does: the rows so
    # far, the tables, exit 130.
    def interrupt(_signum: int, _frame: object) -> None:
        # Raised at once, to stop the run in progress; and remembered, because Python runs
        # a handler wherever the main thread is, a generator's or an object's finalizer
        # included, where the exception is printed and swallowed: the sweep then stops at
        # its next row.
        INTERRUPTED.set()
        raise KeyboardInterrupt

    INTERRUPTED.clear()  # a sweep before this one in the process may have been stopped
    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    diagonal = {"no": [False], "yes": [True], "both": [False, True]}[a.diagonal]
    spec = SweepSpec(mazes=a.mazes, generate=a.generate, seeds=a.seeds, braid=a.braid,
                     planners=a.planners, sensing=a.sensing, tasks=a.task, diagonal=diagonal,
                     level=a.level, bus=a.bus, repeat=a.repeat, record=a.record,
                     figures=a.figures, timeout_s=a.timeout, strategies=a.strategy,
                     robots=a.robots, objectives=a.objective)
    try:
        result = run_sweep(spec, out=a.out, jobs=a.jobs, dask=a.dask, resume=a.resume,
                           fail_fast=a.fail_fast, progress=a.progress,
                           figure=not a.no_figure)
    except MazebotError as e:
        print(f"mazebot sweep: error: {e}", file=sys.stderr)
        return 2
    finally:
        for sig, handler in previous.items():  # the caller's, once the sweep is over
            signal.signal(sig, handler)
    print(f"sweep: {result.done}/{result.total} runs ({result.resumed} resumed), "
          f"{result.failed} failed, {result.runs_per_s:.1f} runs/s on {result.executor}; "
          f"{result.folder}/summary.md")
    if result.stopped == "interrupted":
        print("mazebot sweep: interrupted; --resume finishes it", file=sys.stderr)
        return 130
    if result.stopped:
        print(f"mazebot sweep: {result.stopped}", file=sys.stderr)
        return 1
    return 0
