"""Where a sweep's runs go: this process, a pool of local worker processes, or a Dask
distributed cluster. Each yields rows in the order runs finish; the rows themselves do not
depend on the executor (a run is deterministic given its :class:`~.spec.RunSpec`).

At most a few runs per worker are in flight at once, so a sweep of a million runs holds a
few dozen specs in memory, not a million futures.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
from collections.abc import Generator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from mazebot.common.errors import ConfigError

from .runner import Row, error_text, run_one, what_ran
from .spec import RunSpec

#: Runs handed to each worker ahead of the one it is doing.
AHEAD = 2
#: The most runs in one task of a local pool, and of a Dask cluster.
POOL_BATCH = 4
DASK_BATCH = 8


class Executor(Protocol):
    """Runs specs, yields their rows as they finish; ``stop`` stops handing out runs."""

    name: str

    def rows(self, runs: Sequence[RunSpec]) -> Generator[Row, None, None]: ...

    def stop(self) -> None: ...


class InProcess:
    """Every run in this process, one after another (``--jobs 1``)."""

    name = "local:1"

    def __init__(self) -> None:
        self._stopped = False

    def rows(self, runs: Sequence[RunSpec]) -> Generator[Row, None, None]:
        for run in runs:
            if self._stopped:
                return
            yield run_one(run, executor=self.name)

    def stop(self) -> None:
        self._stopped = True


def _worker_init(parent: int) -> None:
    # The parent handles Ctrl-C (it stops handing out runs and ends the pool); a worker
    # interrupted mid-run would only leave a half-done run behind.
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A worker ends with its parent, however that ends (SIGKILL included): a forked worker
    # holds copies of the pool's pipes, so it would never read their end and wait forever.
    if sys.platform == "linux":
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent:  # it died before the line above took effect
        os._exit(1)


def start_method() -> str:
    """How worker processes start: ``fork`` when this process runs one thread (a worker is
    ready at once, with the explorer already imported: on 200 grid runs of 25 ms, a
    ``spawn`` worker's second of start-up is a fifth of the sweep), ``spawn`` otherwise (a
    fork copies other threads' locks as they are, which can hang the child)."""
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def preload() -> None:
    """Import what a grid run needs before workers fork from this process."""
    import mazebot.services.planner.explore  # noqa: F401
    import mazebot.services.planner.fleet  # noqa: F401
    import mazebot.services.planner.registry  # noqa: F401


class ProcessPool:
    """``jobs`` worker processes on this machine (``--jobs N``), forked or spawned
    (:func:`start_method`).
    A worker that dies (a segfault in a plugin) is replaced; the runs the dead pool held are
    run again one at a time, alone in the pool, and a run whose worker dies then is a failed
    row (the others, which only shared a pool with it, are not)."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ConfigError(f"--jobs: {jobs} is not at least 1")
        self.jobs = jobs
        self.name = f"local:{jobs}"
        self._stopped = False

    def _pool(self) -> ProcessPoolExecutor:
        method = start_method()
        if method == "fork":
            preload()
        return ProcessPoolExecutor(max_workers=self.jobs, initializer=_worker_init,
                                   initargs=(os.getpid(),),
                                   mp_context=multiprocessing.get_context(method))

    def rows(self, runs: Sequence[RunSpec]) -> Generator[Row, None, None]:
        # A few runs per task while many are left (fewer wake-ups of this process, which
        # shares the CPUs with the workers), one at a time towards the end: no worker sits
        # idle while another finishes a batch (guided scheduling, :func:`next_batch`).
        left = list(runs)[::-1]
        # Runs that were in a pool when a worker died, to run again one at a time (alone
        # in the pool: a death then is that run's own).
        suspects: list[RunSpec] = []
        suspected: set[str] = set()
        pool = self._pool()
        pending: dict[Future[list[Row]], list[RunSpec]] = {}
        try:
            while ((left or suspects) and not self._stopped) or pending:
                while not self._stopped and (suspects or left):
                    if suspects:
                        if pending:
                            break  # a suspect runs alone
                        batch = [suspects.pop()]
                    elif len(pending) < self.jobs * (AHEAD + 1):
                        batch = next_batch(left, self.jobs, POOL_BATCH)
                    else:
                        break
                    pending[pool.submit(run_batch, batch, executor=self.name)] = batch
                    if batch[0].key in suspected:
                        break  # nothing beside it
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                broken: list[RunSpec] = []
                for fut in done:
                    batch = pending.pop(fut)
                    try:
                        yield from fut.result()
                    except BrokenProcessPool:
                        broken += batch
                if broken:
                    alone = len(broken) == 1 and not pending and broken[0].key in suspected
                    broken += [run for b in pending.values() for run in b]
                    pending.clear()
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = self._pool()
                    if alone:  # it ran alone: the death was its own
                        yield _crashed(broken[0], self.name)
                    else:
                        suspected.update(run.key for run in broken)
                        suspects += broken
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def stop(self) -> None:
        self._stopped = True


class DaskCluster:
    """A Dask distributed cluster (``--dask tcp://HOST:8786``, or a ``distributed.Client``
    or ``LocalCluster`` given to :func:`mazebot.sweep`). Needs ``mazebot[cluster]`` here
    and mazebot on every worker (``dask worker tcp://HOST:8786`` on each host)."""

    def __init__(self, target: Any) -> None:
        try:
            import distributed
        except ImportError as e:
            raise ConfigError("--dask needs the distributed package: pip install "
                              "'mazebot[cluster]'") from e
        self._own = False
        if isinstance(target, distributed.Client):
            self.client = target
        else:
            address = getattr(target, "scheduler_address", target)
            if not isinstance(address, str):
                raise ConfigError(f"--dask: {target!r} is not a scheduler address, a Client "
                                  "or a cluster")
            try:
                self.client = distributed.Client(address, timeout="10s",
                                                 set_as_default=False)
            except (OSError, ValueError, TypeError) as e:
                raise ConfigError(f"--dask: no Dask scheduler answered at {address}: "
                                  f"{e}") from e
            self._own = True
        self.name = f"dask:{self.client.scheduler.address}"
        self._stopped = False

    def workers(self) -> int:
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def rows(self, runs: Sequence[RunSpec]) -> Generator[Row, None, None]:
        from distributed import as_completed

        # A task per few runs: a grid run takes tens of milliseconds, and the scheduler's
        # work per task (on this host, beside the workers on a small cluster) is not free;
        # fewer towards the end (:func:`next_batch`).
        workers = self.workers()
        left = list(runs)[::-1]
        window = workers * (AHEAD + 1)
        futures: dict[Any, list[RunSpec]] = {}

        def submit() -> Any:
            batch = next_batch(left, workers, DASK_BATCH)
            fut = self.client.submit(run_batch, batch, executor=self.name, pure=False)
            futures[fut] = batch
            return fut

        first = [submit() for _ in range(window) if left]
        if not first:
            return
        ac = as_completed(first, loop=self.client.loop)
        try:
            for fut in ac:
                batch = futures.pop(fut)
                try:
                    rows = fut.result()
                except Exception as e:  # noqa: BLE001 - a worker lost, KilledWorker, ...
                    rows = [_crashed(run, self.name, error_text(e)) for run in batch]
                yield from rows
                if left and not self._stopped:
                    ac.add(submit())
        finally:
            for fut in futures:
                fut.cancel()
            if self._own:
                self.client.close()

    def stop(self) -> None:
        self._stopped = True


def next_batch(left: list[RunSpec], workers: int, most: int) -> list[RunSpec]:
    """The next runs to hand out, taken from the end of ``left`` (the run list reversed):
    a share of what is left per worker, at most ``most`` and at least one, so batches
    shrink as the sweep nears its end and the workers finish together."""
    size = max(1, min(most, len(left) // (workers * 4)))
    batch = left[-size:][::-1]
    del left[-size:]
    return batch


def run_batch(runs: list[RunSpec], *, executor: str) -> list[Row]:
    """Several runs in one task, in order."""
    return [run_one(run, executor=executor) for run in runs]


def _crashed(run: RunSpec, executor: str, why: str = "") -> Row:
    """The failed row of a run whose worker died under it."""
    error = why or ("the worker process died under this run, among others and then alone "
                    "(a crash in native code; or, from a script, a call of mazebot.sweep "
                    "not under if __name__ == \"__main__\":, which every worker runs again)")
    return Row(status="failed", error=error, optimal_moves=None, outcome="failed",
               **what_ran(run, executor=executor))


def make_executor(*, jobs: int | None = None, dask: Any = None) -> Executor:
    """The executor a sweep's options ask for: Dask when ``dask`` is given, else ``jobs``
    local processes (None: the CPU count; 1: this process)."""
    if dask is not None:
        if jobs is not None:
            raise ConfigError("--jobs and --dask: give one (a Dask cluster has its own "
                              "workers)")
        return DaskCluster(dask)
    n = jobs if jobs is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"--jobs: {n} is not at least 1")
    return InProcess() if n == 1 else ProcessPool(n)
