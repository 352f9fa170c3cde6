"""Reading and writing maze files in the standard micromouse formats, auto-detected.

- ASCII drawing: posts ``o`` or ``+``, walls ``---`` and ``|``, cells 4 characters wide and
  2 rows high, ``S`` marks the start cell, ``G`` the goal cell(s), ``.`` in a wall slot is an
  unknown wall; lines after the drawing are description and ignored.
- mms "num" text: one line per cell, ``X Y N E S W`` with 1 = wall.
- 256-byte binary ``.maz`` (16 x 16): byte index ``x * 16 + y``, bits N=1, E=2, S=4, W=8.

Every malformed input raises :class:`common.errors.MazeFormatError` naming file, line, column.
"""

from __future__ import annotations

import errno
import re
import stat
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ConfigError, MazeFormatError
from .grid import DIRECTION_ORDER, step
from .maze import Maze, default_goals
from .messages import OPEN, UNKNOWN, WALL, Cell

POSTS = "o+"
#: The largest maze file read (a 256x256 ASCII drawing is about 0.5 MB).
MAX_MAZE_BYTES = 4 * 1024 * 1024
_NUM_LINE = re.compile(r"^\s*(\d+)\s+(\d+)\s+([01])\s+([01])\s+([01])\s+([01])\s*$")


def seed_maze_path() -> Path:
    """Path of the shipped seed maze (docs/seed.md#maze-and-coordinates)."""
    return Path(str(resources.files("mazebot.common") / "mazes" / "seed.txt"))


def shipped_maze_names() -> list[str]:
    """The mazes that ship with mazebot, by name (``seed``, ...)."""
    folder = resources.files("mazebot.common") / "mazes"
    return sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".txt"))


def maze_file(name_or_path: str | Path) -> Path:
    """A maze given on a command line: a file, else the shipped maze of that name (a file of
    that name wins)."""
    p = Path(name_or_path)
    if not p.exists() and isinstance(name_or_path, str) and \
            name_or_path in shipped_maze_names():
        return seed_maze_path().with_name(f"{name_or_path}.txt")
    return p


def check_maze_path(path: Path, *, what: str) -> Path:
    """``path`` when it names something that exists (whether a regular file is for
    :func:`read_maze_bytes` to check); else a :class:`ConfigError` "<what>: no such file
    <path>", or the OS's reason when it is another (a symlink loop, a folder that cannot be
    searched): ``Path.exists`` says False for those too, and "no such file" misleads."""
    try:
        path.stat()
    except OSError as e:
        if e.errno == errno.ENOENT:
            raise ConfigError(f"{what}: no such file {path}") from e
        loop = " (a symlink loop)" if e.errno == errno.ELOOP else ""
        raise ConfigError(f"{what}: {path}: {e.strerror}{loop}") from e
    return path


def load_maze(path: str | Path | None = None, *, check_reachable: bool = True) -> Maze:
    """Read a maze file in any supported format (auto-detected). ``None`` is the seed maze."""
    p = seed_maze_path() if path is None else Path(path)
    data = read_maze_bytes(p)
    maze = parse_maze(data, filename=str(p))
    maze.name = maze.name or p.stem
    maze.source = str(p)
    if check_reachable:
        check_goal_reachable(maze, filename=str(p))
    return maze


def read_maze_bytes(path: Path) -> bytes:
    """A maze file's bytes: a regular file (not a device, a pipe or a folder) of at most
    :data:`MAX_MAZE_BYTES`, whatever it claims."""
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):
            raise MazeFormatError("not a regular file", file=str(path))
        with path.open("rb") as f:
            data = f.read(MAX_MAZE_BYTES + 1)
    except OSError as e:
        loop = " (a symlink loop)" if e.errno == errno.ELOOP else ""
        raise MazeFormatError(f"cannot read maze file: {e.strerror}{loop}",
                              file=str(path)) from e
    if len(data) > MAX_MAZE_BYTES:
        raise MazeFormatError(f"larger than {MAX_MAZE_BYTES} bytes: not a maze file",
                              file=str(path))
    return data


def parse_maze(data: bytes, *, filename: str = "<maze>") -> Maze:
    """Parse maze bytes, detecting the format from the content."""
    if not data.strip():
        raise MazeFormatError(f"empty maze file ({len(data)} bytes, nothing but blanks): "
                              "expected an ASCII drawing, mms num lines or a 256-byte .maz",
                              file=filename, line=1, column=1)
    if filename.endswith(".maz") or (len(data) == 256 and not _looks_textual(data)):
        return parse_maz(data, filename=filename)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MazeFormatError(f"not a text maze (byte {e.start} is not UTF-8) and not a "
                              f"256-byte .maz file ({len(data)} bytes)", file=filename) from e
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    if _NUM_LINE.match(first):
        return parse_num(text, filename=filename)
    if first.lstrip()[:1] in POSTS:
        return parse_ascii(text, filename=filename)
    raise MazeFormatError("unrecognised maze format: expected an ASCII drawing starting with "
                          "'o' or '+', mms num lines 'X Y N E S W', or a 256-byte .maz",
                          file=filename, line=1, column=1)


def _looks_textual(data: bytes) -> bool:
    return all(b in b"\t\r\n" or 32 <= b < 127 for b in data)


# ----- ASCII --------------------------------------------------------------------------------
def parse_ascii(text: str, *, filename: str = "<maze>") -> Maze:
    lines = text.splitlines()
    # The drawing starts at the first non-blank line; it alternates post rows and cell rows and
    # ends after the last post row that is followed by something that is not a cell row.
    start = 0
    while start < len(lines) and not lines[start].strip():
        start += 1
    if start == len(lines):
        raise MazeFormatError("empty maze drawing", file=filename, line=1, column=1)
    first = lines[start].rstrip()
    indent = len(first) - len(first.lstrip())
    drawing: list[str] = []
    for k in range(start, len(lines)):
        raw = lines[k][indent:].rstrip() if len(lines[k]) >= indent else lines[k].rstrip()
        is_post_row = (k - start) % 2 == 0
        if is_post_row:
            if not raw or raw[0] not in POSTS:
                break
        elif not raw or raw[0] not in "|. ":
            break
        drawing.append(raw)
    if len(drawing) % 2 == 0:
        # Ends on a cell row: the drawing lacks its closing post row.
        ln = start + len(drawing) + 1
        raise MazeFormatError("drawing must end with a row of posts", file=filename, line=ln,
                              column=1)
    height = (len(drawing) - 1) // 2
    width_chars = len(drawing[0])
    if height < 1 or width_chars < 5 or (width_chars - 1) % 4:
        raise MazeFormatError(f"post row is {width_chars} characters; expected 4*width+1 "
                              "with width >= 1 and at least 3 lines", file=filename,
                              line=start + 1, column=width_chars)
    width = (width_chars - 1) // 4
    maze = Maze.empty(width, height, fill=UNKNOWN, goals=())
    start_cell: Cell | None = None
    goals: list[Cell] = []
    for r, row in enumerate(drawing):
        ln = start + r + 1
        # Cell rows may omit trailing spaces only if they are open cells; pad, then check.
        if len(row) > width_chars:
            raise MazeFormatError(f"row is {len(row)} characters, expected {width_chars} "
                                  "(ragged rows)", file=filename, line=ln, column=width_chars + 1)
        if r % 2 == 0:
            if len(row) != width_chars:
                raise MazeFormatError(f"row is {len(row)} characters, expected {width_chars} "
                                      "(ragged rows)", file=filename, line=ln,
                                      column=len(row) + 1)
            j = height - r // 2
            for i in range(width):
                col = 4 * i
                if row[col] not in POSTS:
                    raise MazeFormatError(f"expected a post 'o' or '+', found {row[col]!r}",
                                          file=filename, line=ln, column=col + 1 + indent)
                slot = row[col + 1:col + 4]
                maze.h[j, i] = _slot_state(slot, "-", filename, ln, col + 2 + indent)
            if row[-1] not in POSTS:
                raise MazeFormatError(f"expected a post 'o' or '+', found {row[-1]!r}",
                                      file=filename, line=ln, column=width_chars + indent)
        else:
            row = row.ljust(width_chars)
            y = height - 1 - r // 2
            for i in range(width + 1):
                col = 4 * i
                maze.v[y, i] = _slot_state(row[col], "|", filename, ln, col + 1 + indent)
                if i < width:
                    inner = row[col + 1:col + 4]
                    for off, ch in enumerate(inner):
                        if ch == "S":
                            if start_cell is not None:
                                raise MazeFormatError("a second start cell 'S'", file=filename,
                                                      line=ln, column=col + 2 + off + indent)
                            start_cell = (i, y)
                        elif ch == "G":
                            if (i, y) not in goals:
                                goals.append((i, y))
                        elif ch not in " .":
                            raise MazeFormatError(f"unexpected {ch!r} inside a cell",
                                                  file=filename, line=ln,
                                                  column=col + 2 + off + indent)
    _check_boundary(maze, filename, first_line=start + 1, indent=indent)
    maze.start = start_cell or (0, 0)
    maze.goals = tuple(sorted(goals, key=lambda c: (c[1], c[0]))) or default_goals(width, height)
    return maze


def _slot_state(slot: str, wall_char: str, filename: str, line: int, column: int) -> int:
    s = slot.strip()
    if not s:
        return OPEN
    if "." in s and set(s) <= {"."}:
        return UNKNOWN
    if set(s) == {wall_char} and len(s) == len(slot):
        return WALL
    raise MazeFormatError(f"wall slot {slot!r} is neither {wall_char * len(slot)!r}, open "
                          "nor '.' (unknown)", file=filename, line=line, column=column)


def _check_boundary(maze: Maze, filename: str, *, first_line: int, indent: int) -> None:
    H, W = maze.height, maze.width
    for i in range(W):
        for j, row in ((H, 0), (0, 2 * H)):
            if maze.h[j, i] != WALL:
                raise MazeFormatError("open boundary: the outer wall is missing", file=filename,
                                      line=first_line + row, column=4 * i + 2 + indent)
    for y in range(H):
        for i in (0, W):
            if maze.v[y, i] != WALL:
                raise MazeFormatError("open boundary: the outer wall is missing", file=filename,
                                      line=first_line + 2 * (H - 1 - y) + 1,
                                      column=4 * i + 1 + indent)


def write_ascii(maze: Maze) -> str:
    """The ASCII drawing of a maze (posts 'o', walls '---' and '|', '.' unknown)."""
    out: list[str] = []
    goals = set(maze.goals)
    for j in range(maze.height, -1, -1):
        row = "o"
        for i in range(maze.width):
            s = int(maze.h[j, i])
            row += ("---" if s == WALL else "   " if s == OPEN else " . ") + "o"
        out.append(row)
        if j == 0:
            break
        y = j - 1
        row = ""
        for i in range(maze.width + 1):
            s = int(maze.v[y, i])
            row += "|" if s == WALL else " " if s == OPEN else "."
            if i < maze.width:
                mark = ("S" if (i, y) == maze.start else "") + ("G" if (i, y) in goals else "")
                row += mark.center(3)
        out.append(row)
    return "\n".join(out) + "\n"


# ----- mms num ------------------------------------------------------------------------------
def parse_num(text: str, *, filename: str = "<maze>") -> Maze:
    entries: dict[Cell, tuple[tuple[int, int, int, int], int]] = {}
    for ln, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        m = _NUM_LINE.match(line)
        if not m:
            col = len(line) - len(line.lstrip()) + 1
            raise MazeFormatError("expected 'X Y N E S W' with walls 0 or 1", file=filename,
                                  line=ln, column=col)
        x, y, n, e, s, w = (int(g) for g in m.groups())
        if (x, y) in entries:
            raise MazeFormatError(f"cell ({x}, {y}) listed twice", file=filename, line=ln,
                                  column=1)
        entries[(x, y)] = ((n, e, s, w), ln)
    width = max(x for x, _ in entries) + 1
    height = max(y for _, y in entries) + 1
    if len(entries) != width * height:
        missing = next(c for c in ((x, y) for y in range(height) for x in range(width))
                       if c not in entries)
        raise MazeFormatError(f"wrong size: {len(entries)} cells for a {width}x{height} maze; "
                              f"cell {missing} is missing", file=filename,
                              line=len(text.splitlines()), column=1)
    maze = Maze.empty(width, height, fill=UNKNOWN)
    for (x, y), (walls, ln) in sorted(entries.items(), key=lambda kv: kv[1][1]):
        for d, state, col in zip(("N", "E", "S", "W"), walls, (3, 4, 5, 6), strict=True):
            _set_consistent(maze, (x, y), d, WALL if state else OPEN, filename, ln, col)
    _check_closed_boundary(maze, filename, lambda c: entries[c][1])
    return maze


def _set_consistent(maze: Maze, cell: Cell, d: str, state: int, filename: str, ln: int,
                    field_no: int) -> None:
    old = maze.wall(cell, d)
    if old != UNKNOWN and old != state:
        raise MazeFormatError(f"cell {cell} {d} wall disagrees with its neighbour's side",
                              file=filename, line=ln, column=field_no)
    maze.set_wall(cell, d, state)


def _check_closed_boundary(maze: Maze, filename: str, line_of: Callable[[Cell], int]) -> None:
    """Raise when a cell on the edge of the maze has no outer wall; ``line_of(cell)`` is where
    the file describes that cell (a num line, or a .maz byte offset + 1)."""
    for cell in maze.cells():
        for d in DIRECTION_ORDER:
            if not maze.in_bounds(step(cell, d)) and maze.wall(cell, d) != WALL:
                raise MazeFormatError(f"open boundary: cell {cell} has no {d} wall",
                                      file=filename, line=line_of(cell), column=1)


def write_num(maze: Maze) -> str:
    lines = []
    for x in range(maze.width):
        for y in range(maze.height):
            w = [1 if maze.wall((x, y), d) == WALL else 0 for d in ("N", "E", "S", "W")]
            lines.append(f"{x} {y} {w[0]} {w[1]} {w[2]} {w[3]}")
    return "\n".join(lines) + "\n"


# ----- binary .maz ------------------------------------------------------------------------
_MAZ_BITS = (("N", 1), ("E", 2), ("S", 4), ("W", 8))


def parse_maz(data: bytes, *, filename: str = "<maze>") -> Maze:
    if len(data) != 256:
        raise MazeFormatError(f"wrong size: a .maz file has 256 bytes (16x16), this one has "
                              f"{len(data)}", file=filename, line=1, column=min(len(data), 256) + 1)
    maze = Maze.empty(16, 16, fill=UNKNOWN)
    for x in range(16):
        for y in range(16):
            b = data[x * 16 + y]
            for d, bit in _MAZ_BITS:
                # "line" is the byte offset + 1 for binary files (column 1).
                _set_consistent(maze, (x, y), d, WALL if b & bit else OPEN, filename,
                                x * 16 + y + 1, 1)
    _check_closed_boundary(maze, filename, lambda c: c[0] * 16 + c[1] + 1)
    return maze


def write_maz(maze: Maze) -> bytes:
    if (maze.width, maze.height) != (16, 16):
        raise ValueError(".maz holds 16x16 mazes only")
    out = bytearray(256)
    for x in range(16):
        for y in range(16):
            out[x * 16 + y] = sum(bit for d, bit in _MAZ_BITS if maze.wall((x, y), d) == WALL)
    return bytes(out)


# ----- checks ---------------------------------------------------------------------------------
#: What every command says of a maze whose goal cannot be reached (exit 1: a maze can be
#: like that; a run on it ends with no path).
NO_PATH = "no path: the goal cannot be reached from the start"


def no_path_line(command: str, maze: str) -> str:
    """The one line ``mazebot <command>`` ends with on ``maze`` (its file, else its name)
    when its goal is unreachable."""
    return f"mazebot {command}: {maze}: {NO_PATH}"


def check_goal_reachable(maze: Maze, *, filename: str) -> None:
    """Raise when no goal can be reached from the start through known-open edges."""
    for c in (maze.start, *maze.goals):
        if not maze.in_bounds(c):
            raise MazeFormatError(f"cell {c} is outside the {maze.width}x{maze.height} maze",
                                  file=filename)
    if maze.shortest_path(unknown_open=True) is None:
        g = maze.goals[0]
        line, col = _ascii_position(maze, g)
        raise MazeFormatError(f"unreachable goal: no path from start {maze.start} to goal "
                              f"{g}", file=filename, line=line, column=col)


def _ascii_position(maze: Maze, cell: Cell) -> tuple[int, int]:
    """Line and column of a cell's interior in the ASCII drawing (1-based)."""
    return 2 * (maze.height - 1 - cell[1]) + 2, 4 * cell[0] + 3


def save_maze(maze: Maze, path: str | Path) -> None:
    p = Path(path)
    if p.suffix == ".maz":
        p.write_bytes(write_maz(maze))
    elif p.suffix == ".num":
        p.write_text(write_num(maze))
    else:
        p.write_text(write_ascii(maze))


def known_edges(maze: Maze) -> np.ndarray:
    """Concatenated edge states (h then v), handy for comparisons in tests."""
    return np.concatenate([maze.h.ravel(), maze.v.ravel()])
