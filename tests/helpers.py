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

from mazebot.common.localrouter import free_loopback_port, stop_process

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
    """A child process whose output goes to a log file."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    _log: Any = field(repr=False, default=None)

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_line(self, needle: str, *, timeout_s: float) -> None:
        """Wait until the process's log contains ``needle`` (or fail saying so)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.log_text():
                return
            if self.popen.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.popen.returncode}) before "
                                     f"printing {needle!r}:\n{self.log_text()[-3000:]}")
            # Poll the log file; this is a bounded wait on the process's output, not a sleep
            # that stands in for synchronisation.
            _pause(0.02)
        raise AssertionError(f"timed out after {timeout_s}s waiting for {self.name} to print "
                             f"{needle!r}:\n{self.log_text()[-3000:]}")

    def stop(self, *, timeout_s: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        code = stop_process(self.popen, timeout_s=timeout_s)
        if self._log is not None:
            self._log.close()
        return code


def _pause(seconds: float) -> None:
    # A short bounded poll interval for watching a log file (there is no event to wait on
    # for "a child printed a line" without a pipe reader thread).
    import select

    select.select([], [], [], seconds)


def start_process(name: str, args: Sequence[str], *, log_dir: Path,
                  env: dict[str, str] | None = None) -> Proc:
    log_path = log_dir / f"{name}.log"
    f = open(log_path, "wb")  # noqa: SIM115 - closed by Proc.stop
    popen = subprocess.Popen(list(args), stdout=f, stderr=subprocess.STDOUT,
                             env=env or python_env(), cwd=ROOT)
    return Proc(name, popen, log_path, f)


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
