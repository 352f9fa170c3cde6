"""Files written whole or not at all: a temporary file in the same folder, renamed over the
target once complete, so a reader (``mazebot status``, a user opening a table) never sees a
half-written one and a full disk leaves no partial file."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def write_whole(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole, or raise OSError and leave ``path`` as it was."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
