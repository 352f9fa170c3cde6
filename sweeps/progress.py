"""A sweep's progress: a bar on a terminal (tqdm: done/total, failures, runs/s, ETA), plain
lines every few seconds otherwise (a log, CI), nothing when asked for quiet."""

from __future__ import annotations

import sys
import time
from typing import IO, Any

#: How progress is shown: a bar on a terminal else lines, a bar, lines, nothing.
PROGRESS_MODES = ("auto", "bar", "lines", "quiet")
#: Seconds between two plain progress lines.
LINE_EVERY_S = 5.0


class Progress:
    """Counts runs as they finish and shows it; ``close`` prints the last state."""

    def __init__(self, total: int, *, done: int = 0, stream: IO[str] | None = None,
                 mode: str = "auto") -> None:
        self.total = total
        self.start_done = done
        self.done = done
        self.failed = 0
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.monotonic()
        self._last_line = self.t0
        tty = mode == "bar" or (mode == "auto" and getattr(self.stream, "isatty", bool)())
        self.mode = "quiet" if mode == "quiet" else ("bar" if tty else "lines")
        self._bar: Any = None
        if self.mode == "bar":
            from tqdm import tqdm

            # No monitor thread: worker processes fork from this one (executors).
            tqdm.monitor_interval = 0
            self._bar = tqdm(total=total, initial=done, file=self.stream, unit="run",
                             dynamic_ncols=True, smoothing=0.1)

    @property
    def rate(self) -> float:
        """Runs finished per second in this session (resumed ones not counted)."""
        dt = time.monotonic() - self.t0
        return (self.done - self.start_done) / dt if dt > 0 else 0.0

    def line(self) -> str:
        rate = self.rate
        left = self.total - self.done
        eta = f", ETA {left / rate:.0f} s" if rate > 0 and left else ""
        return (f"sweep: {self.done}/{self.total} runs, {self.failed} failed, "
                f"{rate:.1f} runs/s{eta}")

    def update(self, *, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        if self._bar is not None:
            self._bar.set_postfix(failed=self.failed, refresh=False)
            self._bar.update(1)
        elif self.mode == "lines":
            now = time.monotonic()
            if now - self._last_line >= LINE_EVERY_S:
                self._last_line = now
                print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "lines":
            print(self.line(), file=self.stream, flush=True)
