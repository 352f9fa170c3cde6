"""The launcher for processes: every service a program under supervisord, through the
run's zenoh router; the monitor's session is opened as soon as the router accepts it."""

from __future__ import annotations

import re
import time
import xmlrpc.client
from collections.abc import Callable
from pathlib import Path

from mazebot.common import pipeline as P
from mazebot.common.bus import BaseBus, Bus, BusConfig, NoRouterError
from mazebot.common.errors import MazebotError

from .config import StackConfig, stack_plan
from .launcher import ServiceFailure
from .result import BusName
from .supervise import LaunchError, Supervisor, view_line, view_url_in_log

#: While waiting for the router: the longest connect attempt between two looks at the router
#: program's state.
ROUTER_POLL_S = 0.25


class SupervisedLauncher:
    """The stack's programs under a supervisord of the run folder's own."""

    bus_name: BusName = "zenoh"

    def __init__(self, cfg: StackConfig, out: Path, *, table: P.Table = P.PIPELINE) -> None:
        self.cfg = cfg
        self.out = out
        self.table = tuple(table)
        self.supervisor: Supervisor | None = None
        #: The router endpoint local clients dial (known once started).
        self.endpoint = ""
        self._exited_since: dict[str, float] = {}
        self._view_announced = False
        #: The restarts already said on the console, per program.
        self._said: dict[str, int] = {}

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        plan = stack_plan(self.cfg, self.out, table=self.table)
        plan.write()  # <run dir>/supervisord.conf: supervisorctl -c it status
        self.endpoint = plan.connect
        self.supervisor = Supervisor(self.out)
        self.supervisor.start(foreground=True)
        bus = self._wait_router(plan.connect, timeout_s=30,
                                credentials=str(plan.credentials("run")))
        on_bus(bus)
        return bus

    def _wait_router(self, endpoint: str, *, timeout_s: float, credentials: str = "") -> Bus:
        """The run's bus session, opened as soon as the router (started by supervisord, no
        pipe to read) accepts it: short connect attempts, between two the router program's
        state, so a router that exited fails the run at once with its own last log line;
        else failing after ``timeout_s`` with the router program's state and log."""
        bus_cfg = BusConfig(connect=[endpoint], namespace=self.cfg.namespace,
                            credentials=credentials)
        deadline = time.monotonic() + timeout_s
        first_start: list[int] = []
        while True:
            try:
                return Bus(bus_cfg, "run", connect_timeout_s=max(
                    0.05, min(ROUTER_POLL_S, deadline - time.monotonic()))).__enter__()
            except NoRouterError as e:
                failed = self._router_failed(first_start)
                if failed:
                    raise LaunchError(failed) from e
                if time.monotonic() < deadline:
                    continue
                err: MazebotError = e
            except MazebotError as e:
                err = e
            path = self.out / "logs" / "router.log"
            state = ""
            if self.supervisor is not None and "router" in self.cfg.services:
                try:
                    state = f"; router {self.supervisor.process('router')['statename']}"
                except (OSError, xmlrpc.client.Fault):
                    pass
            tail = path.read_text(errors="replace")[-2000:] if path.exists() else ""
            raise LaunchError(f"router not ready: {err}{state}; see {path}:\n{tail}") from err

    def _router_failed(self, first_start: list[int]) -> str:
        """Why the router program this run started is gone ("" while it may still come up):
        it exited (BACKOFF, EXITED, FATAL), or supervisord started it again since the first
        look (``first_start`` keeps that start time)."""
        if self.supervisor is None or "router" not in self.cfg.services:
            return ""
        try:
            info = self.supervisor.process("router")
        except (OSError, xmlrpc.client.Fault):
            return ""
        if not first_start and info["start"]:
            first_start.append(info["start"])
        restarted = bool(first_start) and info["start"] != first_start[0]
        if info["statename"] not in ("BACKOFF", "EXITED", "FATAL") and not restarted:
            return ""
        path = self.out / "logs" / "router.log"
        return f"the router could not start: {self.supervisor.last_log_line('router')} " \
               f"(see {path})"

    def failed(self, now: float) -> ServiceFailure | None:
        """A program that died for good (FATAL, or EXITED for longer than the crash guard's
        restart delay), with the last line of its log."""
        assert self.supervisor is not None
        for proc in self.supervisor.processes():
            name, state = proc["name"], proc["statename"]
            if state == "EXITED" and name in self.cfg.services:
                # The crash guard restarts it after its delay; one never restarted (or with
                # no restarts allowed) has failed the run at once.
                first = self._exited_since.setdefault(name, now)
                restartable = self.cfg.restart_limit > 0 and \
                    name not in P.never_restarted(self.table)
                if restartable and now - first < self.cfg.restart_delay_s + 5.0:
                    continue
            elif state != "FATAL":
                self._exited_since.pop(name, None)
                continue
            log_path = self.out / "logs" / f"{name}.log"
            lines = log_path.read_text(errors="replace").strip().splitlines() if \
                log_path.exists() else []
            last = next((ln for ln in reversed(lines) if ln.strip()), "(empty log)")
            return ServiceFailure(name, f"{state.lower()} and was not restarted: {last}",
                                  str(log_path))
        return None

    def poll(self, say: Callable[[str], None]) -> None:
        """Say which program was started again since the last look (a restarted service is
        a fault the user must hear of), and where the live view serves once its program has
        said so in its log (its port may be chosen by the system: --view-port 0)."""
        for name, n in self.restarts().items():
            if n > self._said.get(name, 0):
                self._said[name] = n
                say(f"  {name} died and was started again (see "
                    f"{self.out / 'logs' / 'crashguard.log'})")
        if self._view_announced or "view" not in self.cfg.services:
            return
        url = view_url_in_log(self.out / "logs" / "view.log")
        if url:
            self._view_announced = True
            say(f"  {view_line(url)}")

    def log_of(self, service: str) -> str:
        return str(self.out / "logs" / f"{service}.log")

    def restarts(self) -> dict[str, int]:
        """How often the crash guard started each program again (its log says each time)."""
        path = self.out / "logs" / "crashguard.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        found = re.findall(r"crashguard: started (\S+) again", text)
        return {name: found.count(name) for name in dict.fromkeys(found)}

    def stop(self) -> None:
        if self.supervisor is not None:
            self.supervisor.shutdown()
            self.supervisor = None
