"""``mazebot monitor``: the run monitor of a stack ``mazebot up`` started, as one of its
programs. It follows the run like ``mazebot run`` does and, once the run has ended (the goal,
the competition's speed run, no path, a failed service, a limit), stops every other program
in order (the recorder finishes a complete MCAP), writes ``summary.json`` and the figures
in the run folder, and exits; supervisord stays up for ``mazebot status`` until
``mazebot down``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import msgspec

from mazebot.common.bus import BaseBus, configure_logging
from mazebot.common.errors import ConfigError, MazebotError

from .config import MONITOR, StackConfig, credentials_file, secrets_folder
from .monitor import StackRun
from .supervise import Supervisor
from .supervised import SupervisedLauncher

#: The stack's resolved configuration, written by ``mazebot up`` for its monitor and status.
STACK_FILE = "stack.json"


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
