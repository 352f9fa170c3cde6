"""``mazebot bench sweep``: what the sweep engine delivers on this machine.

1. **Grid**: 16x16 competition runs, LIDAR sensing, generated braided mazes (braid 0.3),
   D* Lite and A*, in rounds of ``--jobs 1`` (start-up included), ``--jobs 2`` and two
   independent ``--jobs 1`` sweeps at once (the ceiling of two workers), one right after
   another; whether they give the same rows (timing fields aside). Floors: at least 25
   runs/s per job (the median round); ``--jobs 2`` at least 1.7x ``--jobs 1`` (the median of
   the rounds' ratios).
2. **Physics**: the whole stack on the in-memory bus, ``--record summary``, on generated 8x8
   braided mazes: runs per second with ``--jobs 1`` and ``--jobs 2`` (floor 1.6x), and each
   run's stepping (simulated seconds per wall second) against the simulator's own, the two
   taking turns every few ticks (:class:`_Alternation`): on the same drive (the run's own
   calls replayed; floor 0.7x, the median run) and on ``mazebot bench sim``'s workload on
   the same maze. Beside them, the simulator's own work timed inside each run (its share
   of the stepping). This part runs in a process of its own (:func:`physics_fresh`).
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
from collections.abc import Callable, Iterator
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
def _physics_clock(calls: Calls, busy: list[float]) -> Iterator[dict[str, Any]]:
    """Seconds spent in the simulator's own work (commands, physics, scans, odometry) while
    the block runs in this process: the rest of a stepping run's wall time is the stack's,
    measured at the same moments. Each call is appended to ``calls``, for :class:`_Alternation`;
    the block is given the simulator's methods as they were, untimed."""
    from mazebot.sim.core import Simulation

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
        yield dict(saved)
    finally:
        for n, f in saved.items():
            setattr(Simulation, n, f)


#: Ticks of the run between two turns of the simulator alone (:class:`_Alternation`): about
#: 40 ms of the run, then as much of each yardstick, well inside a phase of this VM's speed
#: (it halves and recovers over seconds), long enough for the caches to be the run's own.
ALTERNATE_TICKS = 20


class _Alternation:
    """While a physics run steps, every :data:`ALTERNATE_TICKS` ticks, the simulator alone
    does the same work in the same thread, timed: the run's own calls of those ticks
    replayed into a world of its own (the same maze, configuration and commands: the same
    drive, scans and contacts), and as many ticks of ``mazebot bench sim``'s workload
    (spinning in the start cell) in a third. The run and its yardsticks are measured at the
    same moments, turn by turn, so the VM's speed, which changes over seconds, is the same
    for both.

    Both sides are wall time, less or plus what the process's other threads (the run's
    monitor) did meanwhile: a yardstick's turn is its wall time less their CPU time in it,
    and the run's time is its wall time between turns plus their CPU time during the turns
    (work the run made, which would otherwise have shared its wall time; counted in full,
    although some of it might have overlapped)."""

    def __init__(self, calls: Calls, busy: list[float], originals: dict[str, Any]) -> None:
        self.calls = calls
        #: :func:`_physics_clock`'s: the run's own physics, of which :attr:`physics_s` is
        #: the part between the first turn and the last.
        self.busy = busy
        self.physics_s = 0.0
        self._busy_mark = 0.0
        #: The simulator's own methods, untimed: the turns are not the run's physics.
        self.originals = originals
        self.run_s = 0.0
        self.replay_s = 0.0
        self.spin_s = 0.0
        #: What a turn raised: the turns stop, and the bench reports it.
        self.error: BaseException | None = None
        self._worlds: list[Any] = []
        self._ticks = 0
        self._spin_k = 0
        self._mark: float | None = None

    def _open(self, sim: Any) -> None:
        """The two worlds, from the run's simulator (its maze and configuration)."""
        from mazebot.sim.core import Simulation

        for _ in range(2):
            self._worlds.append(Simulation(sim.maze, sim.cfg).__enter__())

    def _turn(self) -> None:
        """The simulator alone, the two ways, on the ticks the run has just stepped."""
        from mazebot.sim.bench import spin_command

        now = time.perf_counter()
        run_s = now - self._mark if self._mark is not None else None
        replay, spin = self._worlds
        call = self.originals
        others = 0.0

        def timed(work: Callable[[], None]) -> float:
            nonlocal others
            w0, c0, t0 = time.perf_counter(), time.process_time(), time.thread_time()
            work()
            w1, c1, t1 = time.perf_counter(), time.process_time(), time.thread_time()
            theirs = max(0.0, (c1 - c0) - (t1 - t0))
            others += theirs
            return max(0.0, (w1 - w0) - theirs)

        # The calls the run made since the last turn (this thread appends them), then
        # dropped: the list stays one turn long.
        n = len(self.calls)
        todo = self.calls[:n]
        del self.calls[:n]

        def replayed() -> None:
            for name, args, kwargs in todo:
                call[name](replay, *args, **kwargs)

        def spun() -> None:
            for _ in range(ALTERNATE_TICKS):
                call["apply_command"](spin, *spin_command(self._spin_k))
                call["step_tick"](spin)
                if spin.scan_due():
                    call["scan"](spin)
                call["odometry"](spin)
                self._spin_k += 1

        replay_s = timed(replayed)
        spin_s = timed(spun)
        if run_s is not None:  # the first turn follows the run's start-up, not its ticks
            self.physics_s += self.busy[0] - self._busy_mark
            self.run_s += run_s + others
            self.replay_s += replay_s
            self.spin_s += spin_s
        self._busy_mark = self.busy[0]
        self._mark = time.perf_counter()

    @contextlib.contextmanager
    def during(self) -> Iterator[_Alternation]:
        """Take turns with the physics run started in this process in the block (one)."""
        from mazebot.sim.node import SimService

        advance = SimService.advance

        def alternating(service: Any, command: Any) -> Any:
            if self.error is None and self._ticks % ALTERNATE_TICKS == 0:
                try:
                    if not self._worlds:  # the run's first tick
                        self._open(service.sim)
                    self._turn()
                except Exception as e:  # noqa: BLE001 - the bench's fault, not the run's
                    self.error = e
            self._ticks += 1
            return advance(service, command)

        SimService.advance = alternating  # type: ignore[method-assign,assignment]
        try:
            yield self
        finally:
            SimService.advance = advance  # type: ignore[method-assign]
            # The run has ended (its simulator's thread with it): nobody steps them now.
            for w in self._worlds:
                w.__exit__(None, None, None)

    def ratio(self, yardstick_s: float) -> float:
        """The run's stepping speed as a fraction of the simulator's alone."""
        return yardstick_s / self.run_s if self.run_s else 0.0


def physics(folder: Path, runs: int) -> tuple[list[str], list[str]]:
    """``runs`` physics runs with ``--jobs 1`` then ``--jobs 2``; then, for the stepping
    figure, each maze run once more, taking turns with the simulator alone
    (:class:`_Alternation`): the run's stepping against the simulator's own on the same
    drive, and against ``mazebot bench sim``'s workload on the same maze."""
    import mazebot

    def sweep(name: str, jobs: int, seeds: str) -> Any:
        return mazebot.sweep(generate="8x8", seeds=seeds, braid=0.3, planners=["dstar"],
                             sensing=["lidar"], tasks=["reach"], level="physics",
                             out=folder / name, jobs=jobs)

    one = sweep("physics1", 1, f"1-{runs}")
    two = sweep("physics2", 2, f"1-{runs}")
    drive: list[float] = []
    bench: list[float] = []
    shares: list[float] = []
    same_rows = True
    by_key = {r.key: r for r in one.rows}
    fails: list[str] = []
    for seed in range(1, runs + 1):
        calls: Calls = []
        busy = [0.0]
        with _physics_clock(calls, busy) as originals:
            alt = _Alternation(calls, busy, originals)
            with alt.during():
                row = sweep(f"stepping-{seed}", 1, str(seed)).rows[0]
        if alt.error is not None:
            fails.append(f"physics: the turns with the simulator alone failed on maze "
                         f"{seed}: {alt.error!r}")
        same_rows = same_rows and row.comparable() == by_key[row.key].comparable()
        if alt.run_s:
            drive.append(alt.ratio(alt.replay_s))
            bench.append(alt.ratio(alt.spin_s))
            shares.append(alt.physics_s / alt.run_s)
    ratio = statistics.median(drive) if drive else 0.0

    def per_run(xs: list[float]) -> str:
        return ", ".join(f"{x:.2f}" for x in xs)

    lines = [f"physics: {one.total} runs (8x8 reach, lidar, braid 0.3, dstar; in-memory bus, "
             "--record summary)",
             f"  --jobs 1   {one.runs_per_s:7.3f} runs/s",
             f"  --jobs 2   {two.runs_per_s:7.3f} runs/s = {two.runs_per_s / one.runs_per_s:.2f}x"
             f"; same rows: {_same(one, two)}",
             f"  stepping   each run taking turns with the simulator alone every "
             f"{ALTERNATE_TICKS} ticks (the same moments):",
             f"             median {ratio:.2f}x the simulator's own on the same drive (its "
             f"calls replayed; per run: {per_run(drive)})",
             f"             median {statistics.median(bench) if bench else 0:.2f}x `mazebot "
             f"bench sim`'s workload on the same maze (spinning in the start cell; per run: "
             f"{per_run(bench)})",
             f"             the simulator's own work is a median "
             f"{statistics.median(shares) if shares else 0:.3f} of the run's stepping time "
             f"(per run: {', '.join(f'{x:.3f}' for x in shares)}): the stack costs "
             f"{(1 / statistics.median(shares) - 1) if shares else 0:.0%} on top of the "
             "physics, inside the run; the same rows as without the turns: "
             f"{same_rows}"]
    if two.runs_per_s < PHYSICS_JOBS_FLOOR * one.runs_per_s:
        fails.append(f"physics --jobs 2: {two.runs_per_s / one.runs_per_s:.2f}x < "
                     f"{PHYSICS_JOBS_FLOOR}x")
    if ratio < STEPPING_FLOOR:
        fails.append(f"physics stepping: {ratio:.2f}x < {STEPPING_FLOOR}x")
    if not _same(one, two):
        fails.append("physics: --jobs 1 and --jobs 2 rows differ")
    if not same_rows:
        fails.append("physics: a run taking turns with the simulator gave another row")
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
