"""Child processes whose readiness is a line they print, waited for on an event.

A :class:`Child` is started with its stdout (and stderr) piped; a reader thread copies each
line to the log file (if any), keeps it, and notifies a condition, so
:meth:`Child.wait_for` wakes on each line, like ros2 launch_testing's
``ActiveIoHandler.waitFor``. It returns as soon as a line holding the needle has been
printed (earlier lines count), fails at once naming the process and its exit code when the
child exits first, or fails after the timeout saying what it waited for. Every failure
carries the tail of the child's output. Nothing polls a file or sleeps.

The pipe is drained for the child's whole life, so a chatty child never blocks on a full
pipe; the reader closes the log file at the end of the output.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from .errors import MazebotError

#: After the child exits, how long to let the reader drain what is still in the pipe (a
#: grandchild that inherited the pipe may keep it open: then we stop waiting for it).
DRAIN_S = 2.0


def stop_process(p: subprocess.Popen[bytes], *, timeout_s: float = 10.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
    steps = ((lambda: p.send_signal(signal.SIGINT), timeout_s), (p.terminate, 3.0),
             (p.kill, 3.0))
    for send, wait in steps:
        if p.poll() is not None:
            break
        send()
        try:
            p.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue
    return int(p.returncode if p.returncode is not None else -9)


class ProcessWaitError(MazebotError):
    """A child did not print what was awaited: it exited first, or the wait timed out."""

    def __init__(self, message: str, *, exit_code: int | None, tail: str) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.tail = tail


class ChildExited(ProcessWaitError):
    """The child exited before printing the awaited line."""


class WaitTimeout(ProcessWaitError):
    """The awaited line did not come within the timeout (the child still runs)."""


class Child:
    """A child process with piped output: a reader thread, a log file, waits on lines."""

    def __init__(self, name: str, args: Sequence[str], *, log_path: Path | None = None,
                 env: Mapping[str, str] | None = None, cwd: Path | str | None = None,
                 start_new_session: bool = False) -> None:
        self.name = name
        self.args = list(args)
        self.log_path = log_path
        self._cond = threading.Condition()
        self._lines: list[str] = []
        self._exited = False
        log: IO[bytes] | None = open(log_path, "wb") if log_path is not None else None  # noqa: SIM115
        try:
            self.popen: subprocess.Popen[bytes] = subprocess.Popen(
                self.args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=dict(env) if env is not None else None,
                cwd=cwd, start_new_session=start_new_session)
        except BaseException:
            if log is not None:
                log.close()
            raise
        assert self.popen.stdout is not None
        self._reader = threading.Thread(target=self._read, args=(self.popen.stdout, log),
                                        name=f"{name}-output", daemon=True)
        self._reader.start()
        threading.Thread(target=self._watch_exit, name=f"{name}-exit", daemon=True).start()

    # ----- threads ------------------------------------------------------------------------
    def _read(self, stream: IO[bytes], log: IO[bytes] | None) -> None:
        try:
            for raw in iter(stream.readline, b""):
                if log is not None:
                    log.write(raw)
                    log.flush()
                with self._cond:
                    self._lines.append(raw.decode(errors="replace"))
                    self._cond.notify_all()
        finally:
            stream.close()
            if log is not None:
                log.close()
            with self._cond:
                self._cond.notify_all()

    def _watch_exit(self) -> None:
        self.popen.wait()
        self._reader.join(timeout=DRAIN_S)  # the last lines before the exit count
        with self._cond:
            self._exited = True
            self._cond.notify_all()

    # ----- queries ------------------------------------------------------------------------
    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    def poll(self) -> int | None:
        return self.popen.poll()

    def text(self) -> str:
        """The output so far; all of it once the child has exited (the pipe drained)."""
        if self.popen.poll() is not None:
            self._reader.join(timeout=DRAIN_S)
        return self._text()

    def tail(self, limit: int = 3000) -> str:
        return self.text()[-limit:]

    def _text(self) -> str:
        with self._cond:
            return "".join(self._lines)

    def _describe_tail(self, tail: str) -> str:
        where = f" ({self.log_path})" if self.log_path is not None else ""
        return f"output tail{where}:\n{tail}"

    def wait_for(self, needle: str, *, timeout_s: float) -> str:
        """Wait until the child prints a line holding ``needle``; returns that line.

        Raises :class:`ChildExited` at once when the child exits first, naming it and its
        exit code, or :class:`WaitTimeout` after ``timeout_s``; both with the output tail."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cond:
            while True:
                for line in self._lines[seen:]:
                    if needle in line:
                        return line
                seen = len(self._lines)
                if self._exited:
                    code = self.popen.returncode
                    tail = self._text()[-3000:]
                    raise ChildExited(f"{self.name} exited {code} before printing {needle!r}; "
                                      f"{self._describe_tail(tail)}", exit_code=code, tail=tail)
                left = deadline - time.monotonic()
                if left <= 0:
                    tail = self._text()[-3000:]
                    raise WaitTimeout(f"{self.name} did not print {needle!r} within "
                                      f"{timeout_s:g} s (still running, pid {self.pid}); "
                                      f"{self._describe_tail(tail)}", exit_code=None, tail=tail)
                self._cond.wait(left)  # woken by each line and by the exit

    def wait_exit(self, *, timeout_s: float) -> int:
        """Wait for the child to exit by itself; returns its exit code."""
        return int(self.popen.wait(timeout=timeout_s))

    def stop(self, *, timeout_s: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL (:func:`stop_process`); returns the exit code
        once the output has been drained into the log."""
        code = stop_process(self.popen, timeout_s=timeout_s)
        self._reader.join(timeout=DRAIN_S)
        return code
