"""Shared test helpers: free ports, a real zenoh router, service processes, waiting on the bus.

No sleeping to synchronise: everything waits on a message, an event or a liveliness token
with a timeout, and says what it was waiting for.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mazebot.common.localrouter import free_loopback_port
from mazebot.common.procwait import Child, ProcessWaitError

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    return free_loopback_port()


def python_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RUST_LOG", "error")
    return env


@dataclass
class Proc:
    """A child process whose output is piped: each line goes to a log file and wakes
    :meth:`wait_for_line` (:class:`mazebot.common.procwait.Child`)."""

    name: str
    child: Child = field(repr=False)

    @property
    def popen(self) -> subprocess.Popen[bytes]:
        return self.child.popen

    @property
    def log_path(self) -> Path:
        assert self.child.log_path is not None
        return self.child.log_path

    def log_text(self) -> str:
        return self.child.text()

    def wait_for_line(self, needle: str, *, timeout_s: float) -> str:
        """Wait until the process prints a line holding ``needle`` (earlier lines count);
        fails at once if it exits first, or after the timeout, saying what was awaited."""
        try:
            return self.child.wait_for(needle, timeout_s=timeout_s)
        except ProcessWaitError as e:
            raise AssertionError(str(e)) from None

    def stop(self, *, timeout_s: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        return self.child.stop(timeout_s=timeout_s)


def _pause(seconds: float) -> None:
    # The poll interval of wait_until (a predicate with no event behind it).
    import select

    select.select([], [], [], seconds)


def start_process(name: str, args: Sequence[str], *, log_dir: Path,
                  env: dict[str, str] | None = None) -> Proc:
    child = Child(name, args, log_path=log_dir / f"{name}.log", env=env or python_env(),
                  cwd=ROOT)
    return Proc(name, child)


def mazebot_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "mazebot.common.cli", *args]


def wait_until(pred: Callable[[], bool], *, timeout_s: float, what: str,
               interval_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        _pause(interval_s)
    raise AssertionError(f"timed out after {timeout_s}s waiting for {what}")


def get_from(q: queue.Queue[Any], *, timeout_s: float, what: str) -> Any:
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        raise AssertionError(f"timed out after {timeout_s}s waiting for {what}") from None
