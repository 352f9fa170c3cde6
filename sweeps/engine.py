"""A sweep from its spec to its folder: expand the run list, skip what ``--resume`` finds
done, hand the rest to an executor, append each row as it comes back, and write the tables
at the end (also after Ctrl-C or ``--fail-fast``, with the rows so far)."""

from __future__ import annotations

import platform
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common.errors import ConfigError

from . import results as R
from .executors import Executor, make_executor
from .progress import PROGRESS_MODES, Progress
from .runner import Row, provenance
from .spec import MazeRef, SweepSpec, maze_refs, run_list

#: Set by ``mazebot sweep``'s SIGINT and SIGTERM handler: the sweep stops at its next row
#: even where the handler's KeyboardInterrupt was swallowed (raised in a finalizer).
INTERRUPTED = threading.Event()


class SweepResult(msgspec.Struct, frozen=True, kw_only=True):
    """A finished (or stopped) sweep: its folder, every row in run-list order (resumed ones
    included), the per-group summary (``summary.json``'s ``groups``) and this session's
    figures."""

    folder: str
    rows: list[Row]
    groups: list[dict[str, Any]]
    #: runs in the run list; rows now present; rows that failed; rows found by --resume
    total: int
    done: int
    failed: int
    resumed: int
    #: this session: runs finished per second of wall time (start-up included)
    runs_per_s: float
    wall_s: float
    executor: str
    #: the sweep ended early: Ctrl-C, or --fail-fast at a failed run
    stopped: str = ""


def default_folder() -> Path:
    return Path("sweeps") / datetime.now().strftime("%Y%m%d-%H%M%S")


def _maze_provenance(m: MazeRef) -> dict[str, Any]:
    if m.seed is not None:
        return {"name": m.name, "width": m.width, "height": m.height, "seed": m.seed,
                "braid": m.braid}
    return {"name": m.name, "width": m.width, "height": m.height, "path": m.path,
            "sha256": m.sha256}


def run_sweep(spec: SweepSpec, *, out: Path | None = None, jobs: int | None = None,
              dask: Any = None, resume: bool = False, fail_fast: bool = False,
              progress: str = "auto", figure: bool = True) -> SweepResult:
    """Run ``spec`` into ``out`` (default ``sweeps/<time>``); see :func:`mazebot.sweep`."""
    from mazebot.services.planner.registry import planner_distribution

    t0 = time.perf_counter()
    if progress not in PROGRESS_MODES:
        raise ConfigError(f"--progress: {progress!r} is not one of {', '.join(PROGRESS_MODES)}")
    refs = maze_refs(spec)  # every input checked before a folder is made
    folder = out if out is not None else default_folder()
    runs = run_list(spec, folder=folder.resolve(), mazes=refs)
    executor: Executor = make_executor(jobs=jobs, dask=dask)
    store = R.Results(folder)
    have = {r.key: r for r in store.open(resume=resume)}
    # The inputs of each session of the sweep, in order (a --resume may add runs).
    sessions: list[Any] = []
    if resume and (folder / "sweep.json").is_file():
        try:
            sessions = list(msgspec.json.decode((folder / "sweep.json").read_bytes())
                            .get("sessions", []))
        except (msgspec.DecodeError, AttributeError, TypeError):
            sessions = []  # not ours to keep: the rows are the record
    sessions.append({"spec": spec, "runs": len(runs), "resumed": len(have)})
    (folder / "sweep.json").write_text(msgspec.json.format(msgspec.json.encode(
        {"sessions": sessions}), indent=2).decode() + "\n")
    todo = [r for r in runs if r.key not in have]
    shown = Progress(len(runs), done=len(runs) - len(todo), mode=progress)
    new: dict[str, Row] = {}
    stopped = ""
    rows_iter = executor.rows(todo)
    try:
        for row in rows_iter:
            store.append(row)
            new[row.key] = row
            shown.update(failed=row.status == "failed")
            if INTERRUPTED.is_set():  # a signal whose KeyboardInterrupt was swallowed
                raise KeyboardInterrupt
            if fail_fast and row.status == "failed" and not stopped:
                stopped = f"--fail-fast: {row.key} failed: {row.error}"
                executor.stop()
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        rows_iter.close()
        store.close()
        shown.close()
    wall = time.perf_counter() - t0
    order = {r.key: i for i, r in enumerate(runs)}
    rows = sorted([*(r for k, r in have.items() if k in order), *new.values()],
                  key=lambda r: order[r.key])
    rate = len(new) / wall if wall > 0 else 0.0
    version, commit = provenance()
    summary: dict[str, Any] = {
        "runs": len(rows), "total": len(runs), "failures": sum(r.status == "failed"
                                                                for r in rows),
        "stopped": stopped, "mazes": len(refs),
        "provenance": {
            "mazebot_version": version, "git_commit": commit, "executor": executor.name,
            "host": platform.node(), "python": platform.python_version(),
            "wall_s": round(wall, 3), "runs_timed": len(new), "runs_per_s": round(rate, 3),
            "resumed": len(have), "level": spec.level,
            "planners": {p: list(planner_distribution(p)) for p in spec.planners},
            "mazes": [_maze_provenance(m) for m in refs],
        },
        "groups": R.groups(rows),
        "failed_runs": [{"key": r.key, "error": r.error} for r in rows
                        if r.status == "failed"],
    }
    R.write_tables(folder, rows, summary, figure=figure)
    return SweepResult(folder=str(folder), rows=rows, groups=summary["groups"],
                       total=len(runs), done=len(rows), failed=summary["failures"],
                       resumed=len(have), runs_per_s=round(rate, 3), wall_s=round(wall, 3),
                       executor=executor.name, stopped=stopped)
