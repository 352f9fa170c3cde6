"""The launcher for threads (``mazebot run --bus memory``): the whole pipeline in one
process.

Each service of the pipeline (common.pipeline) that has a bus session runs in a thread of
its own, built by its module's ``thread(ctx)``, each on its own
:class:`~mazebot.common.membus.MemoryBus` session of one
:class:`~mazebot.common.membus.MemoryRouter`, under the same node runtime and with the same
configuration as the processes that supervisord starts. No router, no supervisord, no
process start-up: tests of the pipeline run in a fraction of the time, and a run is the
same, tick for tick, as one through Zenoh (lockstep makes both deterministic).
"""

from __future__ import annotations

import importlib
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mazebot.services.view.live import LiveView

from mazebot.common import pipeline as P
from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.config import deploy_path
from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.threadctx import ThreadContext

from .config import StackConfig, planner_flags, recorder_lag_s
from .launcher import ServiceFailure
from .result import BusName

log = logging.getLogger("mazebot.inproc")


class _Worker(threading.Thread):
    """One service's thread; keeps what ended it."""

    def __init__(self, name: str, target: Callable[[], int]) -> None:
        super().__init__(name=f"mazebot-{name}", daemon=True)
        self.service = name
        self._target_fn = target
        self.error: BaseException | None = None
        self.code: int | None = None

    def run(self) -> None:
        try:
            self.code = self._target_fn()
        except BaseException as e:  # noqa: BLE001 - reported by the run as a failed service
            self.error = e
            log.exception("%s failed", self.service)


def run_until(bus: BaseBus, run: Callable[[StopFlag], int], stop: StopFlag
              ) -> Callable[[], int]:
    """A thread's target running ``run`` until ``stop``, closing ``bus`` after."""
    def target() -> int:
        try:
            return run(stop)
        finally:
            bus.close()

    return target


class _Context:
    """One service's :class:`~mazebot.common.pipeline.ThreadContext`."""

    def __init__(self, launcher: ThreadLauncher, service: P.Service,
                 say: Callable[[str], None]) -> None:
        self.service = service
        self.stack = launcher.cfg
        self.maze = launcher.maze
        self.out = launcher.out
        self.recorder_lag_s = recorder_lag_s(launcher.cfg)
        self.planner_flags = planner_flags(launcher.cfg)
        # Those that hear everything stop after the others (common.pipeline.stop_stages).
        self.stop = launcher.last_stop if service.hears_everything else launcher.first_stop
        self.handles = launcher.handles
        self._launcher = launcher
        self._say = say

    def bus(self) -> BaseBus:
        return self._launcher.session(self.service.name)

    def config_path(self) -> Path:
        return deploy_path(self.service.config, config_dir=self._launcher.config_dir)

    def loop(self, bus: BaseBus, run: Callable[[StopFlag], int]) -> Callable[[], int]:
        return run_until(bus, run, self.stop)

    def say(self, text: str) -> None:
        self._say(text)


class ThreadLauncher:
    """The stack's services as threads of this process, each on its own session of one
    in-memory router."""

    bus_name: BusName = "memory"
    endpoint = ""  # no router: nothing outside this process can watch

    def __init__(self, cfg: StackConfig, out: Path, maze: Maze, *,
                 config_dir: Path | None = None, table: P.Table = P.PIPELINE) -> None:
        self.cfg = cfg
        self.out = out
        self.maze = maze
        # The config folder given, else the stack config's own (as the processes get).
        self.config_dir = config_dir or cfg.config_folder()
        self.table = tuple(table)
        try:
            P.check_services(cfg.services, self.table)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        self.router = MemoryRouter()
        #: The services stop on the first, then those that hear everything on the last.
        self.first_stop = StopFlag()
        self.last_stop = StopFlag()
        #: What services left for the caller (the live view's server, by service name).
        self.handles: dict[str, Any] = {}
        self.workers: list[_Worker] = []

    @property
    def view(self) -> LiveView | None:
        """The live view's server, when the stack has one."""
        return next((self.handles[s.name] for s in self.table if s.name in self.handles
                     and s.thinned), None)

    def session(self, name: str) -> MemoryBus:
        return MemoryBus(self.router, name, namespace=self.cfg.namespace)

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        self.out.mkdir(parents=True, exist_ok=True)
        # The monitor subscribes before any service speaks, so it misses nothing.
        bus = self.session("run")
        on_bus(bus)
        # Those that hear everything first (nothing waits for the view: started after the
        # clock it would miss the first ticks), then in the programs' start order.
        wanted = [s for s in sorted(self.table, key=lambda s: (not s.hears_everything,
                                                                s.priority))
                  if s.bus and s.name in self.cfg.services]
        # Every service is built before any thread starts: a bad config fails the start.
        targets: list[tuple[str, Callable[[], int]]] = []
        for s in wanted:
            ctx: ThreadContext = _Context(self, s, say)
            targets.append((s.name, importlib.import_module(s.module).thread(ctx)))
        for name, target in targets:
            w = _Worker(name, target)
            self.workers.append(w)
            w.start()
        return bus

    def failed(self, now: float) -> ServiceFailure | None:
        for w in self.workers:
            if not w.is_alive() and not self.first_stop.is_set():
                why = f"{type(w.error).__name__}: {w.error}" if w.error else f"exit {w.code}"
                return ServiceFailure(w.service, f"stopped: {why}")
        return None

    def poll(self, say: Callable[[str], None]) -> None:
        """Nothing to announce late: the view's port is known when it starts."""

    def log_of(self, service: str) -> str:
        return ""  # a thread's traceback is in this process's log

    def restarts(self) -> dict[str, int]:
        return {}  # a thread is never started again

    def stop(self) -> None:
        # The clock and the services first, then those that hear everything, so they keep
        # the others' last messages (the recorder finishes the file).
        last = {s.name for s in self.table if s.hears_everything}
        self.first_stop.set()
        for w in self.workers:
            if w.service not in last:
                w.join(timeout=30)
        self.last_stop.set()
        for w in self.workers:
            w.join(timeout=60)
        stuck = [w.service for w in self.workers if w.is_alive()]
        if stuck:
            log.error("still running after stop: %s", ", ".join(stuck))
