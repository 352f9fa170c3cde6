"""The garbage collector's pace while nodes serve ticks in this process.

A tick allocates and frees many container objects (decoded messages and their lists, the
joiner's slots, the planner's and the controller's small structs), nearly all of them freed
by reference counting within the tick: about 25 a tick outlive it. At CPython's default
threshold (700 net allocations), the collector ran every few ticks anyway, every tenth pass
over the older generation too, and now and then over every object the process holds (with
NumPy, numba and matplotlib imported, about 170,000), evicting the simulator's data from
the caches as it went. Measured on 8x8 physics runs with the whole stack in one process
(``mazebot bench sweep``, docs/performance.md): the stepping went from 0.73x to 0.77x the
simulator's own speed on the same drive.

While any node runs, the first generation's threshold is raised to :data:`YOUNG_THRESHOLD`;
the collector still runs (a cycle of garbage is still collected), only less often. The
thresholds in force before are put back when the last node stops, unless someone changed
them meanwhile; a threshold already higher, or a collector switched off (``gc.disable()``,
or a threshold of 0), is left alone.
"""

from __future__ import annotations

import contextlib
import gc
import threading
from collections.abc import Iterator

#: Net container allocations between two collections of the youngest generation while nodes
#: run (CPython's default is 700).
YOUNG_THRESHOLD = 10_000

_lock = threading.Lock()
_depth = 0
#: The thresholds before the first block and the ones it set (None: it set none).
_saved: tuple[tuple[int, ...], tuple[int, ...]] | None = None


@contextlib.contextmanager
def steady() -> Iterator[None]:
    """Raise the youngest generation's threshold for the block; nestable, and from several
    threads (each node of an in-process stack runs in one)."""
    global _depth, _saved
    with _lock:
        if _depth == 0:
            now = gc.get_threshold()
            if gc.isenabled() and 0 < now[0] < YOUNG_THRESHOLD:
                ours = (YOUNG_THRESHOLD, *now[1:])
                gc.set_threshold(*ours)
                _saved = (now, ours)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _saved is not None:
                before, set_here = _saved
                if gc.get_threshold() == set_here:  # nobody changed them meanwhile
                    gc.set_threshold(*before)
                _saved = None


__all__ = ["YOUNG_THRESHOLD", "steady"]
