"""``mazebot bench sweep``: what the sweep engine delivers on this machine.

1. **Grid**: 16x16 competition runs, LIDAR sensing, generated braided mazes (braid 0.3),
   D* Lite and A*, in rounds of ``--jobs 1`` (start-up included), ``--jobs 2`` and two
   independent ``--jobs 1`` sweeps at once (the ceiling of two workers), one right after
   another; whether they give the same rows (timing fields aside). Floors: at least 25
   runs/s per job (the median round); ``--jobs 2`` at least 1.7x ``--jobs 1`` (the median of
   the rounds' ratios).
2. **Physics**: the whole stack on the in-memory bus, ``--record summary``, on generated 8x8
   braided mazes: runs per second with ``--jobs 1`` and ``--jobs 2`` (floor 1.6x), and each
   run's stepping factor (simulated seconds per wall second while stepping) against the
   simulator's own on the same maze (``mazebot bench sim``'s workload, its mean tick),
   taken just before and just after it: floor 0.7x, the median run. Beside it, the
   simulator's own work timed inside each run (its share of the stepping), and the run's
   own calls to the simulator replayed into the simulator alone right after. This part
   runs in a process of its own (:func:`physics_fresh`).
3. **Dask**: rounds of ``--jobs 1`` and a two-worker Dask ``LocalCluster`` (loopback):
   floor 1.5x, the same rows. Last: the cluster's threads stay in this process, and would
   make the local pools spawn their workers instead of forking them.

Ratios are measured in one run of this bench, on the same machine, each within its round:
this VM's speed drifts by a third from minute to minute, which a ratio of figures measured
minutes apart would take for the engine's.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

GRID_JOBS_FLOOR = 1.7
DASK_FLOOR = 1.5
PHYSICS_JOBS_FLOOR = 1.6
RUNS_PER_S_FLOOR = 25.0
STEPPING_FLOOR = 0.7


def _spin(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i % 7
    return s


def machine_scaling(n: int = 4_000_000) -> float:
    """This machine's own speed-up of pure-Python arithmetic in 2 processes over 1 (a VM's
    two CPUs rarely give 2x): a first look; the grid rounds measure the ceiling for the
    sweep's own workload (:func:`two_alone`)."""
    import multiprocessing

    t = time.perf_counter()
    _spin(n)
    _spin(n)
    one = time.perf_counter() - t
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # started before the clock
        t = time.perf_counter()
        pool.map(_spin, [n, n])
        two = time.perf_counter() - t
    return one / two


def _same(a: Any, b: Any) -> bool:
    return [r.comparable() for r in a.rows] == [r.comparable() for r in b.rows]


def _median_ratio(pairs: list[tuple[float, float]]) -> float:
    """The median over rounds of each round's ratio (a round's two figures are measured one
    right after the other, so the machine's drift between rounds cancels out)."""
    return statistics.median(b / a for a, b in pairs) if pairs else 0.0


def _ratios(pairs: list[tuple[float, float]]) -> str:
    return ", ".join(f"{b / a:.2f}x" for a, b in pairs)


def _half_sweep(folder: str, seeds: str) -> float:
    """One ``--jobs 1`` sweep of the grid workload on some of its mazes, in a process of its
    own (modules imported before the clock starts): its runs/s."""
    from mazebot.sweeps.executors import preload

    preload()
    return _grid_sweep(Path(folder), seeds, jobs=1).runs_per_s


def two_alone(folder: Path, seeds: int) -> float:
    """Runs/s of two independent ``--jobs 1`` sweeps at once, each on half the mazes, in two
    processes started beforehand: what two processes of this workload get out of this
    machine at this moment, the ceiling of any two-worker executor."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    half = seeds // 2
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_spin, [1000, 1000]))  # both started before the sweeps
        rates = pool.map(_half_sweep, [str(folder / "a"), str(folder / "b")],
                         [f"1-{half}", f"{half + 1}-{seeds}"])
        return sum(rates)


def _grid_sweep(out: Path, seeds: str, **kw: Any) -> Any:
    """The grid workload (16x16 competition, lidar, braid 0.3, dstar and astar) on the
    mazes of ``seeds``, into ``out``."""
    import mazebot

    return mazebot.sweep(generate="16x16", seeds=seeds, braid=0.3, planners=["dstar", "astar"],
                         sensing=["lidar"], tasks=["competition"], out=out, **kw)


def grid(folder: Path, seeds: int, *, rounds: int) -> tuple[list[str], list[str], Any]:
    """``rounds`` rounds of ``--jobs 1``, ``--jobs 2`` and two independent ``--jobs 1``
    sweeps at once, one after another; each ratio is taken within its round. Also returns
    the first round's ``--jobs 1`` result, for :func:`dask_rounds` to compare rows with."""
    from mazebot.sweeps.executors import start_method

    def sweep(name: str, **kw: Any) -> Any:
        return _grid_sweep(folder / name, f"1-{seeds}", **kw)

    fails: list[str] = []
    ones: list[Any] = []
    twos: list[tuple[float, float]] = []
    alone: list[tuple[float, float]] = []
    methods: set[str] = set()
    for k in range(rounds):
        one = sweep(f"jobs1-{k}", jobs=1)
        methods.add(start_method())
        two = sweep(f"jobs2-{k}", jobs=2)
        ones.append(one)
        twos.append((one.runs_per_s, two.runs_per_s))
        alone.append((one.runs_per_s, two_alone(folder / f"alone-{k}", seeds)))
        if not (_same(ones[0], one) and _same(one, two)):
            fails.append(f"grid: rows differ between --jobs 1 and 2 in round {k + 1}")
    per_job = statistics.median(o.runs_per_s for o in ones)
    lines = [f"grid: {ones[0].total} runs (16x16 competition, lidar, braid 0.3, dstar and "
             f"astar), {rounds} rounds of --jobs 1, --jobs 2 (workers started by "
             f"{' and '.join(sorted(methods))}); ratios within each round",
             f"  --jobs 1   median {per_job:7.1f} runs/s (start-up included; rounds: "
             + ", ".join(f"{o.runs_per_s:.1f}" for o in ones) + ")",
             f"  --jobs 2   median {_median_ratio(twos):.2f}x --jobs 1 (rounds: "
             f"{_ratios(twos)})",
             f"             two independent --jobs 1 sweeps at once, half the mazes each: "
             f"median {_median_ratio(alone):.2f}x (rounds: {_ratios(alone)}), the ceiling "
             "of any two workers here",
             f"  same rows with --jobs 1 and 2, in every round: {not fails}"]
    if per_job < RUNS_PER_S_FLOOR:
        fails.append(f"grid --jobs 1: {per_job:.1f} runs/s < {RUNS_PER_S_FLOOR}")
    if _median_ratio(twos) < GRID_JOBS_FLOOR:
        fails.append(f"grid --jobs 2: {_median_ratio(twos):.2f}x < {GRID_JOBS_FLOOR}x")

    return lines, fails, ones[0]


def dask_rounds(folder: Path, seeds: int, *, rounds: int, reference: Any
                ) -> tuple[list[str], list[str]]:
    """``rounds`` rounds of ``--jobs 1`` and a two-worker Dask ``LocalCluster``. Last in the
    bench: a cluster leaves threads behind in this process, and from a process with other
    threads a local pool's workers are spawned, not forked (each then imports mazebot
    inside the timed sweep, as a user's threaded script would see)."""
    import distributed

    from mazebot.sweeps.executors import preload

    def sweep(name: str, **kw: Any) -> Any:
        return _grid_sweep(folder / name, f"1-{seeds}", **kw)

    fails: list[str] = []
    dasks: list[tuple[float, float]] = []
    with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", silence_logs=40) as cluster:
        # Part of the cluster's start-up, as on a cluster that outlives one sweep: each
        # worker imports the explorer once.
        with distributed.Client(cluster, set_as_default=False) as client:
            client.run(preload)
        for k in range(rounds):
            one = sweep(f"dask-jobs1-{k}", jobs=1)
            d = sweep(f"dask-{k}", dask=cluster)
            dasks.append((one.runs_per_s, d.runs_per_s))
            if not (_same(reference, one) and _same(one, d)):
                fails.append(f"grid: rows differ between --jobs 1 and Dask in round {k + 1}")
    lines = [f"dask: {rounds} rounds of --jobs 1 and a two-worker LocalCluster (cluster "
             "start-up not included)",
             f"  dask       median {_median_ratio(dasks):.2f}x --jobs 1 (rounds: "
             f"{_ratios(dasks)}); same rows: {not fails}"]
    if _median_ratio(dasks) < DASK_FLOOR:
        fails.append(f"grid dask: {_median_ratio(dasks):.2f}x < {DASK_FLOOR}x")
    return lines, fails


#: The simulator's own work, what ``mazebot bench sim`` times.
_SIM_WORK = ("apply_command", "step_tick", "scan", "odometry")
#: Calls to the simulator's own work, in order: (method, arguments, keyword arguments).
Calls = list[tuple[str, tuple[Any, ...], dict[str, Any]]]


@contextlib.contextmanager
def _physics_clock(calls: Calls) -> Iterator[list[float]]:
    """Seconds spent in the simulator's own work (commands, physics, scans, odometry) while
    the block runs in this process: the rest of a stepping run's wall time is the stack's,
    measured at the same moments. Each call is appended to ``calls``, for :func:`_replay`."""
    from mazebot.sim.core import Simulation

    busy = [0.0]
    saved = {n: getattr(Simulation, n) for n in _SIM_WORK}

    def timed(name: str, f: Any) -> Any:
        @functools.wraps(f)
        def call(self: Any, *args: Any, **kwargs: Any) -> Any:
            calls.append((name, args, kwargs))
            t = time.perf_counter()
            try:
                return f(self, *args, **kwargs)
            finally:
                busy[0] += time.perf_counter() - t

        return call

    for n, f in saved.items():
        setattr(Simulation, n, timed(n, f))
    try:
        yield busy
    finally:
        for n, f in saved.items():
            setattr(Simulation, n, f)


def _replay(maze: Any, calls: Calls) -> float:
    """Seconds the simulator alone takes for a run's own calls, in their order (the same
    commands, so the same drive, scans and contacts): the physics of that run, without the
    stack beside it."""
    from mazebot.sim.config import SimConfig
    from mazebot.sim.core import Simulation

    busy = 0.0
    with Simulation(maze, SimConfig()) as sim:
        for name, args, kwargs in calls:
            f = getattr(sim, name)
            t = time.perf_counter()
            f(*args, **kwargs)
            busy += time.perf_counter() - t
    return busy


def physics(folder: Path, runs: int) -> tuple[list[str], list[str]]:
    """``runs`` physics runs with ``--jobs 1`` then ``--jobs 2``; then, for the stepping
    figure, each maze run once more alone, between two runs of the simulator alone on that
    maze (:func:`~mazebot.sim.bench.bench_maze`: the same world, stepping, scanning and
    publishing nothing), so that each run's ratio is taken against the simulator at the
    same moments on the same maze."""
    import mazebot
    from mazebot.sim.bench import bench_maze
    from mazebot.sim.config import SimConfig

    def sweep(name: str, jobs: int, seeds: str) -> Any:
        return mazebot.sweep(generate="8x8", seeds=seeds, braid=0.3, planners=["dstar"],
                             sensing=["lidar"], tasks=["reach"], level="physics",
                             out=folder / name, jobs=jobs)

    one = sweep("physics1", 1, f"1-{runs}")
    two = sweep("physics2", 2, f"1-{runs}")
    pairs: list[tuple[float, float]] = []
    shares: list[float] = []
    replays: list[float] = []
    for seed in range(1, runs + 1):
        maze = mazebot.generate_maze(8, 8, seed=seed, braid=0.3)
        before = bench_maze(maze, SimConfig(), ticks=600, scans=50)
        calls: Calls = []
        with _physics_clock(calls) as busy:
            row = sweep(f"stepping-{seed}", 1, str(seed)).rows[0]
        # The same calls into the simulator alone, right after the run: the stack's whole
        # cost (its own work, and what it makes the simulator's cost beside it).
        alone = _replay(maze, calls)
        after = bench_maze(maze, SimConfig(), ticks=600, scans=50)
        # The simulator alone just before and just after the run: its mean time per tick,
        # over every tick as the run's stepping factor is (the median chunk that
        # ``mazebot bench sim`` reports leaves out the slow moments the run has to count).
        tick_ms = (before.ms_per_tick_mean + after.ms_per_tick_mean) / 2.0
        sim_rtf = SimConfig().tick_s * 1e3 / tick_ms
        if row.stepping_factor and row.sim_time_s:
            pairs.append((sim_rtf, row.stepping_factor))
            stepping_s = row.sim_time_s / row.stepping_factor
            shares.append(busy[0] / stepping_s)
            replays.append(alone / stepping_s)
    ratio = _median_ratio(pairs)
    lines = [f"physics: {one.total} runs (8x8 reach, lidar, braid 0.3, dstar; in-memory bus, "
             "--record summary)",
             f"  --jobs 1   {one.runs_per_s:7.3f} runs/s",
             f"  --jobs 2   {two.runs_per_s:7.3f} runs/s = {two.runs_per_s / one.runs_per_s:.2f}x"
             f"; same rows: {_same(one, two)}",
             f"  stepping   median {ratio:.2f}x the simulator's own on the same maze just "
             f"before and after (per run: {_ratios(pairs)}; the stack "
             f"{statistics.median(b for _, b in pairs) if pairs else 0:.1f}x real time, the "
             f"simulator {statistics.median(a for a, _ in pairs) if pairs else 0:.1f}x)",
             f"             within each run, the simulator's own work is a median "
             f"{statistics.median(shares) if shares else 0:.3f} of its stepping time "
             f"(per run: {', '.join(f'{x:.3f}' for x in shares)}): the stack costs "
             f"{(1 / statistics.median(shares) - 1) if shares else 0:.0%} on top of the "
             "physics, measured at the same moments",
             f"             the run's own calls replayed into the simulator alone, right "
             f"after: a median {statistics.median(replays) if replays else 0:.2f}x of the "
             f"run's stepping time (per run: {', '.join(f'{x:.2f}' for x in replays)}): the "
             "physics of that very drive, without the stack beside it"]
    fails = []
    if two.runs_per_s < PHYSICS_JOBS_FLOOR * one.runs_per_s:
        fails.append(f"physics --jobs 2: {two.runs_per_s / one.runs_per_s:.2f}x < "
                     f"{PHYSICS_JOBS_FLOOR}x")
    if ratio < STEPPING_FLOOR:
        fails.append(f"physics stepping: {ratio:.2f}x < {STEPPING_FLOOR}x")
    if not _same(one, two):
        fails.append("physics: --jobs 1 and --jobs 2 rows differ")
    failed = [r.key for r in one.rows + two.rows if r.status == "failed"]
    if failed:
        fails.append(f"physics: failed runs {failed}")
    return lines, fails


FAILED = "FLOOR FAILED: "


def physics_fresh(runs: int) -> list[str]:
    """:func:`physics` in a process of its own, as a user's physics sweep runs: its lines
    printed as they come, its failed floors returned. (In the process that had just run the
    grid rounds, the same runs stepped at 0.52x and 0.59x the simulator alone, against 0.67x
    to 0.72x in fresh ones; docs/sweeps.md.)"""
    import subprocess

    done = subprocess.run([sys.executable, "-m", "mazebot.common.cli", "bench", "sweep",
                           "--physics-only", "--physics-runs", str(runs)],
                          stdout=None, stderr=subprocess.PIPE, text=True, check=False)
    fails = []
    for line in done.stderr.splitlines():
        if line.startswith(FAILED):
            fails.append(line.removeprefix(FAILED))
        else:  # its warnings, as the part would print them in this process
            print(line, file=sys.stderr)
    if done.returncode and not fails:
        tail = done.stderr.strip().splitlines()[-1:] or [f"exit {done.returncode}"]
        fails = [f"physics: the bench's physics process failed: {tail[0]}"]
    return fails


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=100,
                   help="grid mazes (two planners each: 200 runs by default)")
    p.add_argument("--physics-runs", type=int, default=8, help="physics runs (0: skip)")
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    p.add_argument("--rounds", type=int, default=3,
                   help="grid rounds of --jobs 1, --jobs 2 and Dask (ratios per round)")
    # The physics part alone, in the process this bench starts for it (see physics_fresh).
    p.add_argument("--physics-only", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.physics_only:
        with tempfile.TemporaryDirectory(prefix="mazebot-bench-physics-") as scratch:
            lines, fails = physics(Path(scratch), a.physics_runs)
        print("\n".join(lines), flush=True)
        for f in fails:
            print(f"{FAILED}{f}", file=sys.stderr)
        return 1 if fails else 0
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-sweep-") as scratch:
        print(f"machine: pure-Python work in 2 processes runs {machine_scaling():.2f}x one "
              "(a first look; each grid round measures the ceiling for its workload)", flush=True)
        lines, fails, reference = grid(Path(scratch), a.seeds, rounds=max(1, a.rounds))
        print("\n".join(lines), flush=True)
        if a.physics_runs > 0:
            fails += physics_fresh(a.physics_runs)
        if not a.no_dask:
            more, more_fails = dask_rounds(Path(scratch), a.seeds, rounds=max(1, a.rounds),
                                           reference=reference)
            print("\n".join(more), flush=True)
            fails += more_fails
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for f in fails:
        print(f"{FAILED}{f}", file=sys.stderr)
    return 1 if fails else 0
