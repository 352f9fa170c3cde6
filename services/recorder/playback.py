"""What both replays (onto the bus, into a planner) share: the progress bar, the wait for
subscribers, the router connect timeout.

A module of its own so that :mod:`.replay` (the CLI, which dispatches ``--into planner``) and
:mod:`.replay_planner` both import it and neither imports the other's internals.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from typing import IO

from mazebot.common.bus import StopFlag, TypedPublisher

#: Seconds the replay's session waits for a router before giving up (``--connect-timeout``).
DEFAULT_CONNECT_TIMEOUT_S = 10.0


class Progress:
    """A one-line progress bar on a stream (redrawn at most 10 times a second)."""

    def __init__(self, total: int, *, stream: IO[str] | None = None, width: int = 30,
                 label: str = "replay") -> None:
        self.total = max(total, 1)
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.label = label
        self.done = 0
        self.stamp_ns = 0
        self._last_draw = 0.0

    def update(self, done: int, stamp_ns: int | None = None, *, force: bool = False) -> None:
        self.done = done
        if stamp_ns is not None:
            self.stamp_ns = stamp_ns
        now = time.monotonic()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * self.width)
        self.stream.write(f"\r{self.label} [{bar:<{self.width}}] {frac * 100:5.1f}% "
                          f"{done}/{self.total} msgs  t={self.stamp_ns / 1e9:.1f} s")
        self.stream.flush()

    def close(self) -> None:
        self.update(self.done, force=True)
        self.stream.write("\n")
        self.stream.flush()


def wait_matching(pubs: Iterable[TypedPublisher], *, timeout_s: float,
                  stop: StopFlag | None = None) -> list[str]:
    """Wait until every publisher has a subscriber (a put right after a subscriber appears
    can be lost otherwise); returns the keys still unmatched after ``timeout_s``."""
    pending = list(pubs)
    deadline = time.monotonic() + timeout_s
    while pending and time.monotonic() < deadline and not (stop and stop.is_set()):
        pending = [p for p in pending if not p.matching()]
        if pending:
            time.sleep(0.02)  # polling Zenoh's matching status; there is no event to wait on
    return [p.key for p in pending]
