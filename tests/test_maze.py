"""Maze files: the three formats, ASCII round trip, errors naming file/line/column, the
generator's mazes connected and reproducible, and ``mazebot maze show``."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mazebot.common.errors import MazeFormatError
from mazebot.common.maze import Maze, default_goals
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import (
    load_maze,
    parse_ascii,
    parse_maze,
    save_maze,
    write_ascii,
    write_maz,
    write_num,
)
from mazebot.common.messages import OPEN, UNKNOWN, WALL
from tests.helpers import mazebot_cmd, python_env

SEED_PATH_18 = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4), (1, 4),
                (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (3, 6), (3, 5), (4, 5), (4, 4)]


def test_seed_maze_is_the_report_scenario() -> None:
    m = load_maze()
    assert (m.width, m.height, m.start, m.goals) == (6, 8, (0, 0), ((4, 4),))
    assert m.cell_center(m.start) == (0.5, 0.5) and m.cell_center(m.goals[0]) == (4.5, 4.5)
    assert m.shortest_path(unknown_open=False) == SEED_PATH_18


def test_maze_show_prints_size_start_goal_and_shortest_path() -> None:
    out = subprocess.run(mazebot_cmd("maze", "show"), capture_output=True, text=True,
                         env=python_env(), timeout=60, check=True).stdout
    assert "6 x 8 cells" in out
    assert "start:  (0, 0)" in out and "goals:  (4, 4)" in out
    assert "shortest path: 18 moves" in out


def test_ascii_round_trip_keeps_every_edge_start_and_goals(tmp_path: Path) -> None:
    m = load_maze()
    m.set_wall((2, 3), "N", UNKNOWN)  # unknown walls survive too
    text = write_ascii(m)
    back = parse_ascii(text, filename="rt.txt")
    assert np.array_equal(back.h, m.h) and np.array_equal(back.v, m.v)
    assert (back.start, back.goals) == (m.start, m.goals)
    assert write_ascii(back) == text


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_num_and_maz_formats_read_back_the_same_maze(tmp_path: Path, seed: int) -> None:
    m = generate(16, 16, seed=seed, braid=0.3)
    for name, data in (("m.num", write_num(m).encode()), ("m.maz", write_maz(m))):
        p = tmp_path / name
        p.write_bytes(data)
        back = load_maze(p)
        assert np.array_equal(back.h, m.h) and np.array_equal(back.v, m.v), name
        # Unmarked start is (0, 0), unmarked goal the 2x2 centre.
        assert back.start == (0, 0) and back.goals == ((7, 7), (8, 7), (7, 8), (8, 8))


def test_format_is_detected_from_content_not_name(tmp_path: Path) -> None:
    m = generate(16, 16, seed=3)
    p = tmp_path / "noext"
    p.write_bytes(write_maz(m))
    assert np.array_equal(load_maze(p).h, m.h)
    p.write_text(write_num(m))
    assert np.array_equal(load_maze(p).v, m.v)


def test_plain_ascii_with_plus_posts_and_default_goal() -> None:
    text = "+---+---+---+\n|           |\n+   +---+   +\n|           |\n+---+---+---+\n"
    m = parse_maze(text.encode(), filename="plus.txt")
    assert (m.width, m.height, m.start, m.goals) == (3, 2, (0, 0), ((1, 0), (1, 1)))
    assert m.wall((1, 0), "N") == WALL and m.wall((0, 0), "N") == OPEN


def test_default_goals_are_the_centre() -> None:
    assert default_goals(5, 5) == ((2, 2),)
    assert default_goals(6, 8) == ((2, 3), (3, 3), (2, 4), (3, 4))


GOOD = ("o---o---o\n"
        "| S     |\n"
        "o   o   o\n"
        "|     G |\n"
        "o---o---o\n")


def _with_line(text: str, line: int, new: str) -> str:
    lines = text.splitlines()
    lines[line - 1] = new
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name,text,line,column,words", [
    ("ragged", _with_line(GOOD, 3, "o   o   o---o"), 3, 10, "ragged"),
    ("ragged-short", _with_line(GOOD, 3, "o   o"), 3, 6, "ragged"),
    ("open-top", _with_line(GOOD, 1, "o---o   o"), 1, 6, "open boundary"),
    ("open-side", _with_line(GOOD, 4, "      G |"), 4, 1, "open boundary"),
    ("bad-slot", _with_line(GOOD, 3, "o-- o   o"), 3, 2, "wall slot"),
    ("unreachable", ("o---o---o\n| S |   |\no---o   o\n|     G |\no---o---o\n"), 4, 7,
     "unreachable goal"),
    ("no-closing-posts", "o---o---o\n| S   G |\n", 3, 1, "end with a row of posts"),
])
def test_malformed_ascii_names_file_line_column(tmp_path: Path, name: str, text: str, line: int,
                                                 column: int, words: str) -> None:
    p = tmp_path / f"{name}.txt"
    p.write_text(text)
    with pytest.raises(MazeFormatError) as err:
        load_maze(p)
    e = err.value
    assert (e.file, e.line, e.column) == (str(p), line, column), str(e)
    assert words in str(e) and str(e).startswith(f"{p}:{line}:{column}:")


def test_malformed_num_and_maz_name_the_place(tmp_path: Path) -> None:
    m = generate(4, 4, seed=1)
    lines = write_num(m).splitlines()
    p = tmp_path / "bad.num"
    p.write_text("\n".join(lines[:5] + ["1 2 x 0 0 0"] + lines[6:]) + "\n")
    with pytest.raises(MazeFormatError, match=r"bad\.num:6:1: expected 'X Y N E S W'"):
        load_maze(p)
    p.write_text("\n".join(lines[:-1]) + "\n")  # a missing cell: wrong size
    with pytest.raises(MazeFormatError, match="wrong size"):
        load_maze(p)
    q = tmp_path / "short.maz"
    q.write_bytes(write_maz(generate(16, 16, seed=2))[:200])
    with pytest.raises(MazeFormatError, match=r"short\.maz:1:201: wrong size"):
        load_maze(q)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(MazeFormatError, match="cannot read maze file"):
        load_maze(tmp_path / "nope.txt")


@settings(max_examples=40, deadline=None)
@given(w=st.integers(2, 20), h=st.integers(2, 20), seed=st.integers(0, 2**31),
       braid=st.sampled_from([0.0, 0.3, 1.0]))
def test_generated_mazes_are_connected_closed_and_reproducible(w: int, h: int, seed: int,
                                                               braid: float) -> None:
    m = generate(w, h, seed=seed, braid=braid)
    assert m.reachable(unknown_open=False) == set(m.cells()), f"seed {seed}"
    assert (m.h[0] == WALL).all() and (m.h[h] == WALL).all()
    assert (m.v[:, 0] == WALL).all() and (m.v[:, w] == WALL).all()
    assert UNKNOWN not in m.h and UNKNOWN not in m.v
    again = generate(w, h, seed=seed, braid=braid)
    assert np.array_equal(m.h, again.h) and np.array_equal(m.v, again.v)
    interior_open = int((m.h[1:h] == OPEN).sum() + (m.v[:, 1:w] == OPEN).sum())
    if braid == 0.0:
        assert interior_open == w * h - 1  # a perfect maze is a spanning tree
    else:
        assert interior_open >= w * h - 1


def test_braiding_removes_dead_ends_and_makes_loops() -> None:
    def dead_ends(m: Maze) -> int:
        return sum(1 for c in m.cells()
                   if sum(m.wall(c, d) == OPEN for d in "ENWS") == 1)

    perfect = generate(16, 16, seed=5)
    braided = generate(16, 16, seed=5, braid=1.0)
    assert dead_ends(braided) < dead_ends(perfect) // 4
    assert (int((braided.h == OPEN).sum() + (braided.v == OPEN).sum())
            > int((perfect.h == OPEN).sum() + (perfect.v == OPEN).sum()))


def test_save_maze_writes_the_format_of_the_suffix(tmp_path: Path) -> None:
    m = generate(16, 16, seed=9, braid=0.5)
    for suffix in (".txt", ".num", ".maz"):
        p = tmp_path / f"m{suffix}"
        save_maze(m, p)
        back = load_maze(p)
        assert np.array_equal(back.h, m.h), suffix


def test_maz_bytes_are_read_with_the_standard_layout(tmp_path: Path) -> None:
    """Hand-built bytes, independent of our writer: byte x*16+y, bits N=1 E=2 S=4 W=8."""
    data = bytearray(256)
    for x in range(16):
        for y in range(16):
            b = 0
            if y == 15:
                b |= 1
            if x == 15:
                b |= 2
            if y == 0:
                b |= 4
            if x == 0:
                b |= 8
            data[x * 16 + y] = b
    # One interior wall: east of cell (3, 5), i.e. west of (4, 5).
    data[3 * 16 + 5] |= 2
    data[4 * 16 + 5] |= 8
    p = tmp_path / "one.maz"
    p.write_bytes(bytes(data))
    m = load_maze(p)
    assert m.wall((3, 5), "E") == WALL and m.wall((4, 5), "W") == WALL
    assert m.wall((5, 3), "E") == OPEN  # not transposed
    assert m.wall((3, 5), "N") == OPEN and m.wall((0, 0), "S") == WALL
    assert int((m.v[:, 1:16] == WALL).sum() + (m.h[1:16] == WALL).sum()) == 1


def test_num_lines_are_read_with_the_standard_layout(tmp_path: Path) -> None:
    """mms num: 'X Y N E S W' per cell, 1 = wall; a 2x1 maze with a wall between the cells
    and a north wall only where the lines say so."""
    p = tmp_path / "two.num"
    p.write_text("0 0 1 1 1 1\n1 0 1 1 1 1\n")
    m = parse_maze(p.read_bytes(), filename=str(p))
    assert (m.width, m.height) == (2, 1)
    assert m.wall((0, 0), "E") == WALL and m.wall((1, 0), "W") == WALL
    p.write_text("0 0 1 0 1 1\n1 0 1 1 1 0\n")
    m = parse_maze(p.read_bytes(), filename=str(p))
    assert m.wall((0, 0), "E") == OPEN
    p.write_text("0 0 1 0 1 1\n1 0 1 1 1 1\n")  # the two sides of one edge disagree
    with pytest.raises(MazeFormatError, match=r"two\.num:2:6: .*disagrees"):
        parse_maze(p.read_bytes(), filename=str(p))


def test_maze_gen_cli_writes_a_reproducible_file(tmp_path: Path) -> None:
    outs = []
    for name in ("a.txt", "b.txt"):
        out = tmp_path / name
        r = subprocess.run(mazebot_cmd("maze", "gen", "--width", "8", "--height", "6", "--seed",
                                       "11", "--braid", "0.5", "--out", str(out)),
                           capture_output=True, text=True, env=python_env(), timeout=60)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_text())
    assert outs[0] == outs[1]
    m = load_maze(tmp_path / "a.txt")
    assert (m.width, m.height) == (8, 6) and m.reachable(unknown_open=False) == set(m.cells())
    bad = subprocess.run(mazebot_cmd("maze", "gen", "--width", "0", "--height", "6", "--seed",
                                     "1", "--out", str(tmp_path / "c.txt")),
                         capture_output=True, text=True, env=python_env(), timeout=60)
    assert bad.returncode == 2 and "at least 1x1" in bad.stderr
