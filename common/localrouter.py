"""A private zenoh router for a tool that needs a bus of its own (e.g. replay into the
planner with nothing else running), and stopping child processes with escalation."""

from __future__ import annotations

import contextlib
import logging
import socket
import sys
from collections.abc import Iterator

from .errors import MazebotError
from .procwait import Child, ProcessWaitError, stop_process

log = logging.getLogger("mazebot.localrouter")

__all__ = ["free_loopback_port", "local_router", "stop_process"]


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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
        router = Child(f"the private router on {endpoint}", args)
        try:
            router.wait_for("router ready", timeout_s=ready_timeout_s)
            break
        except ProcessWaitError as e:
            router.stop()
            last = str(e)
            log.warning("%s", last)
    else:
        raise MazebotError(last)
    try:
        yield endpoint
    finally:
        code = router.stop()
        if code == 0:
            log.info("private router %s stopped (exit 0)", endpoint)
        else:
            log.warning("the private router %s exited %d:\n%s", endpoint, code,
                        router.tail(2000))
