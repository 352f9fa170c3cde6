"""``mazebot monitor``: the run monitor of a stack ``mazebot up`` started, as one of its
programs. It follows the run like ``mazebot run`` does and, once the run has ended (the goal,
the competition's speed run, no path, a failed service, a limit), stops every other program
in order (the recorder finishes a complete MCAP), writes ``summary.json`` and the figures
in the run folder, and exits; supervisord stays up for ``mazebot status`` until
``mazebot down``."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import msgspec

from mazebot.common.atomic import write_whole
from mazebot.common.bus import BaseBus, configure_logging
from mazebot.common.errors import ConfigError, MazebotError

from .config import MONITOR, StackConfig, credentials_file, secrets_folder
from .monitor import Progress, StackRun
from .supervise import PROGRESS_FILE, RunProgress, Supervisor
from .supervised import SupervisedLauncher

#: The stack's resolved configuration, written by ``mazebot up`` for its monitor and status.
STACK_FILE = "stack.json"

log = logging.getLogger("mazebot.monitor")


class ProgressWriter:
    """Rewrites the run folder's progress file (:class:`~.supervise.RunProgress`) from the
    monitor's :class:`~.monitor.Progress` every ``every_s`` while the run goes on, and once
    more at its end, for ``mazebot status``. Each write goes to a temporary file renamed over
    the old one, so a reader sees a whole file; one that fails (a full disk) is logged once
    and the run carries on."""

    def __init__(self, run_dir: Path, progress: Progress, *, every_s: float = 1.0) -> None:
        self.path = run_dir / PROGRESS_FILE
        self.progress = progress
        self.every_s = every_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="progress", daemon=True)
        self._failed = False

    def snapshot(self) -> RunProgress:
        p = self.progress
        arrived = list(p.arrived)  # appended to by the monitor's thread meanwhile
        return RunProgress(sim_time_s=round(p.sim_s, 3), moves=max(len(arrived) - 1, 0),
                           status=p.status, phase=p.phase,
                           cell=arrived[-1] if arrived else None, collisions=p.collisions)

    def write(self) -> None:
        try:
            write_whole(self.path, msgspec.json.encode(self.snapshot()))
        except OSError as e:
            if not self._failed:
                self._failed = True
                log.warning("cannot write %s: %s (mazebot status shows less)", self.path,
                            e.strerror or e)

    def _loop(self) -> None:
        while not self._stop.wait(self.every_s):
            self.write()

    def __enter__(self) -> ProgressWriter:
        self.write()
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.write()


class AttachedLauncher(SupervisedLauncher):
    """The programs of a supervisord already running (``mazebot up``'s): nothing to start;
    the run's end stops them, all but the monitor itself, and leaves supervisord up."""

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        self.supervisor = Supervisor(self.out)
        self.endpoint = (self.out / "router.endpoint").read_text().strip()
        creds = credentials_file(secrets_folder(self.cfg, self.out), "run")
        bus = self._wait_router(self.endpoint, timeout_s=60, credentials=str(creds))
        on_bus(bus)
        return bus

    def stop(self) -> None:
        if self.supervisor is not None:
            self.supervisor.stop_stages(exclude=(MONITOR,))
            self.supervisor = None


def read_stack(run_dir: Path) -> StackConfig:
    path = run_dir / STACK_FILE
    try:
        return msgspec.json.decode(path.read_bytes(), type=StackConfig)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror} (is it a mazebot up run "
                          "folder?)") from e
    except msgspec.DecodeError as e:
        raise ConfigError(f"{path}: {e}") from e


def main(run_dir: Path) -> int:
    cfg = read_stack(run_dir)
    stack = StackRun(cfg, run_dir, launcher=AttachedLauncher(cfg, run_dir.resolve()))
    try:
        stack.start()
        with ProgressWriter(run_dir, stack.progress):
            outcome = stack.watch()
    finally:
        stack.stop()
    result = stack.finish()
    print(f"run ended: {outcome}: {result.message}; {result.moves} moves, "
          f"{result.sim_time_s:.1f} s simulated; summary.json in {run_dir}", flush=True)
    return 0


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot monitor", description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", type=Path, required=True, help="the stack's run folder")
    p.add_argument("--log-level", default="INFO")
    a = p.parse_args(argv)
    configure_logging(a.log_level)
    try:
        return main(a.run_dir)
    except MazebotError as e:
        print(f"mazebot monitor: error: {e}", file=sys.stderr)
        return 2
