"""One error root for mazebot; every message says what was wrong and where."""

from __future__ import annotations


class MazebotError(Exception):
    """Root of every error mazebot raises on purpose."""


class MazeFormatError(MazebotError):
    """A maze file is malformed. The message names the file, line and column (1-based)."""

    def __init__(self, message: str, *, file: str, line: int = 0, column: int = 0) -> None:
        self.file = file
        self.line = line
        self.column = column
        self.reason = message
        super().__init__(f"{file}:{line}:{column}: {message}")


class ConfigError(MazebotError):
    """A configuration file or flag is invalid; the message names the file and field path."""


class DecodeError(MazebotError):
    """A message payload did not decode into its registered type."""


class BagError(MazebotError):
    """An MCAP file is not readable as a mazebot recording."""
