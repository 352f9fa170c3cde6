"""Writing a matplotlib figure to a PNG file whole or not at all (every figure mazebot
writes: run.png, pid.png, a sweep's moves.png)."""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import MazebotError

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class FigureError(MazebotError):
    """A figure could not be written; the message names the file and the OS's reason."""


def save_figure(fig: Figure, out: Path, *, dpi: int) -> Path:
    """Write ``fig`` as a PNG at ``out`` and close it. The PNG goes to a temporary file in
    ``out``'s folder renamed over ``out`` once complete, so a full disk or an unwritable
    folder leaves neither a 0-byte nor a partial ``out`` (an older ``out`` stays as it was).
    Raises :class:`FigureError` when the file cannot be written."""
    tmp = out.with_name(f".{out.name}.{secrets.token_hex(4)}.tmp")
    created = False
    try:
        # "x": a new file of the mode the umask gives (mkstemp's would be 0600).
        with open(tmp, "xb") as f:
            created = True
            fig.savefig(f, format="png", dpi=dpi)
        os.replace(tmp, out)
        created = False
    except OSError as e:
        raise FigureError(f"cannot write figure {out}: {e.strerror or e}") from e
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
        if created:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return out


__all__ = ["FigureError", "save_figure"]
