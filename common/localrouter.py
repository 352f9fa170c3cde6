"""A private zenoh router for a tool that needs a bus of its own (e.g. replay into the
planner with nothing else running), and stopping child processes with escalation."""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import IO

from .errors import MazebotError

log = logging.getLogger("mazebot.localrouter")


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


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _LineWatcher:
    """Drains a child's output pipe in a thread (so the pipe never fills), keeps the text
    and signals when a line contains ``needle`` or the output ends (the child exited)."""

    def __init__(self, stream: IO[bytes], needle: str) -> None:
        self.needle = needle
        self.lines: list[str] = []
        self.found = False
        self.changed = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace")
            self.lines.append(line)
            if self.needle in line:
                self.found = True
                self.changed.set()
        self.changed.set()  # end of output

    def text(self, limit: int = 2000) -> str:
        return "".join(self.lines)[-limit:]


@contextlib.contextmanager
def local_router(*, ready_timeout_s: float = 30.0, attempts: int = 3) -> Iterator[str]:
    """A zenoh router of our own on a free loopback port, for the duration of the block:
    yields its endpoint; stopped with SIGINT at the end (its exit code is checked). A router
    that exits before it is ready (e.g. the port was taken meanwhile) is retried on another
    port."""
    last = ""
    for _ in range(attempts):
        endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        args = [sys.executable, "-m", "mazebot.common.cli", "router", "--listen", endpoint]
        log.info("starting a private router: %s", " ".join(args))
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        assert proc.stdout is not None
        watch = _LineWatcher(proc.stdout, "router ready")
        deadline = time.monotonic() + ready_timeout_s
        while not watch.found and proc.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            watch.changed.wait(left)
            watch.changed.clear()
        if watch.found:
            break
        code = stop_process(proc)
        last = (f"the private router on {endpoint} "
                + (f"exited {code}" if watch.changed.is_set() else
                   f"was not ready in {ready_timeout_s:g} s")
                + f" before printing 'router ready':\n{watch.text()}")
        log.warning("%s", last)
    else:
        raise MazebotError(last)
    try:
        yield endpoint
    finally:
        code = stop_process(proc)
        if code == 0:
            log.info("private router %s stopped (exit 0)", endpoint)
        else:
            log.warning("the private router %s exited %d:\n%s", endpoint, code,
                        watch.text())
