"""Where a tick's time goes: timing of the runtime's phases in every process of a run, for
``mazebot bench stack --profile``.

Off unless ``$MAZEBOT_PROFILE`` names a folder; then each bus session (one per service)
keeps, in memory, the time spent per phase (decode, encode, put, step, waiting) and the
wall-clock instant of every message it published or received (topic, stamp), and writes
them to ``<folder>/<service>.<pid>.json`` when the process exits (or on :func:`dump_all`).
Wall-clock instants (``time.time_ns``) of different processes on one host compare, so the
benchmark can follow each tick from the simulator through every service and back
(:mod:`mazebot.services.launch.tickprofile`). The monitor of ``mazebot run`` is not on the
tick's path and is not timed.
"""

from __future__ import annotations

import atexit
import json
import os
import threading
import time
from pathlib import Path

ENV = "MAZEBOT_PROFILE"
#: Sessions that are not on the tick's path.
UNTIMED = frozenset({"run"})


class Timing:
    """One service's phases and message instants."""

    def __init__(self, service: str, folder: Path) -> None:
        self.service = service
        self.folder = folder
        #: phase -> [seconds, count]
        self.phases: dict[str, list[float]] = {}
        #: (event, topic, stamp_ns, wall ns): event "sent" (just before the put), "recv"
        #: (the bus's callback, before decoding), "ready" (the step begins).
        self.marks: list[tuple[str, str, int, int]] = []
        self._lock = threading.Lock()
        self.cpu0 = time.process_time()
        self.wall0 = time.monotonic()

    def add(self, phase: str, seconds: float) -> None:
        with self._lock:
            p = self.phases.get(phase)
            if p is None:
                self.phases[phase] = [seconds, 1]
            else:
                p[0] += seconds
                p[1] += 1

    def mark(self, event: str, topic: str, stamp_ns: int, wall_ns: int) -> None:
        self.marks.append((event, topic, stamp_ns, wall_ns))  # list.append is atomic

    def dump(self) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{self.service}.{os.getpid()}.json"
        with self._lock:
            data = {"service": self.service, "pid": os.getpid(),
                    "cpu_s": time.process_time() - self.cpu0,
                    "wall_s": time.monotonic() - self.wall0,
                    "phases": self.phases, "marks": list(self.marks)}
        path.write_text(json.dumps(data))
        return path


_ALL: dict[str, Timing] = {}
_LOCK = threading.Lock()


def for_service(service: str) -> Timing | None:
    """The timing of ``service`` in this process, or None when profiling is off."""
    folder = os.environ.get(ENV, "")
    if not folder or service in UNTIMED:
        return None
    with _LOCK:
        t = _ALL.get(service)
        if t is None:
            if not _ALL:
                atexit.register(dump_all)
            t = _ALL[service] = Timing(service, Path(folder))
        return t


def dump_all() -> list[Path]:
    """Write every timing of this process (at exit, or by an in-process run)."""
    with _LOCK:
        timings = list(_ALL.values())
        _ALL.clear()
    return [t.dump() for t in timings]
