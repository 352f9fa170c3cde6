"""A supervisord event listener: restart a crashed program after a delay, at most N times.

supervisord itself restarts a program that crashes *while starting* with a back-off, but
restarts one that crashes *while running* at once and forever. mazebot's programs run with
``autorestart = false`` and this listener does the restarts instead: on an unexpected exit
(``PROCESS_STATE_EXITED`` with ``expected:0``, e.g. a crash or a SIGKILL) it waits
``--delay`` seconds, then starts the program again over supervisord's RPC interface; past
``--limit`` restarts of one program it gives up and logs why. Programs named by
``--exclude`` are never restarted: the simulator, whose world and clock would start again at
tick 0 under a running pipeline (``mazebot run`` then fails the run, naming it).

The listener speaks supervisord's protocol on stdin/stdout; its log goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import threading
import xmlrpc.client
from collections import Counter
from collections.abc import Callable
from typing import TextIO

from supervisor import childutils


class CrashGuard:
    """The decision logic, independent of the protocol: which exits to restart, and when."""

    def __init__(self, *, delay_s: float, limit: int,
                 restart: Callable[[str], None], log: Callable[[str], None],
                 schedule: Callable[[float, Callable[[], None]], None],
                 exclude: frozenset[str] = frozenset()) -> None:
        self.delay_s = delay_s
        self.limit = limit
        self.exclude = exclude
        self.restarts: Counter[str] = Counter()
        self._restart = restart
        self._log = log
        self._schedule = schedule

    def on_event(self, eventname: str, payload: dict[str, str]) -> None:
        if eventname != "PROCESS_STATE_EXITED" or payload.get("expected") != "0":
            return
        name = payload["processname"]
        if name in self.exclude:
            self._log(f"crashguard: {name} exited unexpectedly (pid {payload.get('pid')}); "
                      "not restarted by design (it cannot resume where it was)")
            return
        if self.restarts[name] >= self.limit:
            self._log(f"crashguard: {name} exited unexpectedly (pid {payload.get('pid')}); "
                      f"restart limit {self.limit} reached, leaving it stopped")
            return
        self.restarts[name] += 1
        self._log(f"crashguard: {name} exited unexpectedly (pid {payload.get('pid')}); "
                  f"restarting in {self.delay_s:g} s ({self.restarts[name]}/{self.limit})")
        self._schedule(self.delay_s, lambda: self._restart(name))


def main(delay_s: float, limit: int, *, exclude: frozenset[str] = frozenset(),
         stdin: TextIO = sys.stdin,
         stdout: TextIO = sys.stdout, stderr: TextIO = sys.stderr) -> int:
    url = _server_url()

    def log(text: str) -> None:
        print(text, file=stderr, flush=True)

    def restart(name: str) -> None:
        # A proxy per call: restarts run in timer threads and must not share a connection.
        rpc = childutils.getRPCInterface({"SUPERVISOR_SERVER_URL": url})
        try:
            rpc.supervisor.startProcess(name, False)
            log(f"crashguard: started {name} again")
        except (OSError, xmlrpc.client.Fault) as e:
            log(f"crashguard: could not restart {name}: {e}")

    def schedule(delay: float, fn: Callable[[], None]) -> None:
        t = threading.Timer(delay, fn)
        t.daemon = True
        t.start()

    guard = CrashGuard(delay_s=delay_s, limit=limit, restart=restart, log=log,
                       schedule=schedule, exclude=exclude)
    protocol = childutils.EventListenerProtocol()
    while True:
        headers, payload = protocol.wait(stdin, stdout)
        try:
            guard.on_event(headers.get("eventname", ""), childutils.get_headers(payload))
        finally:
            protocol.ok(stdout)


def _server_url() -> str:
    import os

    url = os.environ.get("SUPERVISOR_SERVER_URL")
    if not url:
        raise SystemExit("crashguard must run under supervisord (SUPERVISOR_SERVER_URL unset)")
    return url


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mazebot.services.launch.crashguard",
                                description=__doc__)
    p.add_argument("--delay", type=float, default=1.0, help="seconds before a restart")
    p.add_argument("--limit", type=int, default=5, help="restarts per program at most")
    p.add_argument("--exclude", action="append", default=[], metavar="PROGRAM",
                   help="never restart this program (repeatable)")
    a = p.parse_args(argv)
    return main(a.delay, a.limit, exclude=frozenset(a.exclude))


if __name__ == "__main__":
    sys.exit(cli())
