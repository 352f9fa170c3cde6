"""Output into a pipe that its reader closed early (``mazebot bag info FILE | head``)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable


def quiet_broken_pipe(fn: Callable[[], int]) -> int:
    """Run ``fn``; when stdout's reader has gone (BrokenPipeError), end quietly instead of
    with a traceback: exit 0, as the reader took what it wanted. Stdout is pointed at
    /dev/null so the interpreter's final flush cannot fail again."""
    try:
        code = fn()
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 0
