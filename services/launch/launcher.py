"""What starts and stops a stack's services for a run: the interface the run monitor
(:mod:`.monitor`) drives, and the failure it reports.

Two launchers implement it: :class:`~.supervised.SupervisedLauncher` (every service a
process under supervisord, through a zenoh router) and :class:`~.inproc.ThreadLauncher`
(every service a thread of this process on the in-memory bus).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from mazebot.common.bus import BaseBus

from .result import BusName


@dataclass(frozen=True)
class ServiceFailure:
    """A service that stopped for good: its name, its last error line, its log's path ("" for
    a thread, whose traceback is in this process's log)."""

    service: str
    reason: str
    log: str = ""

    def message(self) -> str:
        return f"{self.service} {self.reason}" + (f" (see {self.log})" if self.log else "")


class Launcher(Protocol):
    #: "zenoh" or "memory".
    bus_name: BusName
    #: The router endpoint a tool dials to watch the run ("" without a router).
    endpoint: str

    def start(self, say: Callable[[str], None],
              on_bus: Callable[[BaseBus], None]) -> BaseBus:
        """Start the services; returns the monitor's own session on their bus, which is
        handed to ``on_bus`` (to subscribe) before any service can publish on it. ``say``
        prints a progress line."""
        ...

    def failed(self, now: float) -> ServiceFailure | None:
        """A service that stopped for good, checked about once a second; else None."""
        ...

    def poll(self, say: Callable[[str], None]) -> None:
        """Once a second while the run goes: say what became known (the live view's URL)."""
        ...

    def stop(self) -> None:
        """Stop every service (the recorder last, so the recording is complete); idempotent."""
        ...

    def log_of(self, service: str) -> str:
        """The path of ``service``'s log ("" when its output is this process's own log)."""
        ...

    def restarts(self) -> dict[str, int]:
        """How often each service was started again after it died (none: not in it)."""
        ...
