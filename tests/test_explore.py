"""``mazebot explore``: the seed's numbers (docs/seed.md#figures-reproduced) through the
command, JSON output, exit codes; the sensing rules of the explorer."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mazebot.common.grid import DIRECTION_ORDER, edge_index
from mazebot.common.maze import Maze
from mazebot.common.mazeio import save_maze
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.services.planner.explore import sense
from mazebot.services.planner.explorecli import cli
from tests.helpers import ROOT, mazebot_cmd, python_env
from tests.test_planner import SEED_SHORTEST, SEED_TRAVERSAL, walled_goal_maze


def test_explore_json_reproduces_the_seed_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--planner", "seed", "--sensing", "cell", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reached"] is True
    assert [tuple(c) for c in out["traversed"]] == SEED_TRAVERSAL
    assert out["moves"] == 30
    assert [tuple(c) for c in out["shortest"]] == SEED_SHORTEST
    assert out["optimal_moves"] == 18


def test_explore_text_names_the_traversal_and_the_shortest_path(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["--planner", "astar", "--sensing", "lidar"]) == 0
    text = capsys.readouterr().out
    assert "moves: 20" in text
    assert "shortest path found: (0,0) (1,0) (1,1)" in text and "18 moves" in text


def test_explore_unsolvable_maze_exits_non_zero_with_a_clear_message(tmp_path: Path) -> None:
    maze_file = tmp_path / "walled.txt"
    save_maze(walled_goal_maze(), maze_file)
    done = subprocess.run(mazebot_cmd("explore", "--maze", str(maze_file), "--planner", "dstar",
                                      "--json"), capture_output=True, text=True, timeout=60,
                          env=python_env(), cwd=ROOT)
    assert done.returncode == 1, done.stderr
    out = json.loads(done.stdout)
    assert out["reached"] is False and out["status"] == "no_path"
    assert out["optimal_moves"] is None
    assert "no path: the goal cannot be reached from the start" in done.stderr


def test_explore_bad_maze_file_is_an_error_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("hello\n")
    assert cli(["--maze", str(bad)]) == 2
    assert "bad.txt" in capsys.readouterr().err


# ----- sensing ----------------------------------------------------------------------------------
def _known_edges(m: Maze) -> set[tuple[str, int, int]]:
    return ({("h", int(j), int(i)) for j, i in zip(*np.nonzero(m.h != UNKNOWN), strict=True)}
            | {("v", int(j), int(i)) for j, i in zip(*np.nonzero(m.v != UNKNOWN), strict=True)})


def _edges_of(cells: list[Cell]) -> set[tuple[str, int, int]]:
    return {edge_index(c, d) for c in cells for d in DIRECTION_ORDER}


def _sensed(true: Maze, cell: Cell, sensing: str) -> tuple[Maze, int]:
    known = true.unknown_copy()
    changed = sense(true, known, cell, sensing)  # type: ignore[arg-type]
    return known, changed


def _assert_learned_exactly(true: Maze, known: Maze, changed: int, cells: list[Cell]) -> None:
    """``known`` holds the true four walls of ``cells`` and nothing else."""
    expected = _edges_of(cells)
    got = _known_edges(known)
    assert got == expected, (f"learned beyond the cells {cells}: {sorted(got - expected)}; "
                             f"missing {sorted(expected - got)}")
    assert changed == len(expected)
    assert np.array_equal(known.h[known.h != UNKNOWN], true.h[known.h != UNKNOWN])
    assert np.array_equal(known.v[known.v != UNKNOWN], true.v[known.v != UNKNOWN])


def test_lidar_senses_three_cells_down_an_open_corridor() -> None:
    corridor = Maze.empty(6, 1, fill=OPEN, boundary=WALL, goals=[(5, 0)])
    known, changed = _sensed(corridor, (0, 0), "lidar")
    _assert_learned_exactly(corridor, known, changed, [(0, 0), (1, 0), (2, 0), (3, 0)])
    # Cell 4 shares its west wall with cell 3 and nothing else is known about it.
    assert [corridor.wall((4, 0), d) for d in "NES"] == [WALL, OPEN, WALL]
    assert [known.wall((4, 0), d) for d in "WNES"] == [OPEN, UNKNOWN, UNKNOWN, UNKNOWN]
    # Sensing again learns nothing new.
    assert sense(corridor, known, (0, 0), "lidar") == 0
    # Cell sensing: the robot's own cell only.
    known, changed = _sensed(corridor, (0, 0), "cell")
    _assert_learned_exactly(corridor, known, changed, [(0, 0)])


def test_lidar_stops_at_the_first_wall() -> None:
    corridor = Maze.empty(6, 1, fill=OPEN, boundary=WALL, goals=[(5, 0)])
    corridor.set_wall((1, 0), "E", WALL)
    known, changed = _sensed(corridor, (0, 0), "lidar")
    # Cells 0 and 1; the wall between 1 and 2 is one of cell 1's walls, so it is known.
    _assert_learned_exactly(corridor, known, changed, [(0, 0), (1, 0)])
    assert known.wall((2, 0), "W") == WALL and known.wall((2, 0), "E") == UNKNOWN
    # From the middle of the corridor, both ways: west to the wall at 1|2, east to the end.
    known, changed = _sensed(corridor, (2, 0), "lidar")
    _assert_learned_exactly(corridor, known, changed, [(2, 0), (3, 0), (4, 0), (5, 0)])


def test_lidar_looks_in_all_four_directions() -> None:
    # A 9x9 open room, the robot in the centre (4, 4); a different wall on each side, so
    # each direction reaches its own depth: east 3 cells (the limit), north 1, west 0, south 2.
    room = Maze.empty(9, 9, fill=OPEN, boundary=WALL, goals=[(8, 8)])
    room.set_wall((4, 5), "N", WALL)
    room.set_wall((4, 4), "W", WALL)
    room.set_wall((4, 2), "S", WALL)
    known, changed = _sensed(room, (4, 4), "lidar")
    east = [(5, 4), (6, 4), (7, 4)]
    north = [(4, 5)]
    south = [(4, 3), (4, 2)]
    _assert_learned_exactly(room, known, changed, [(4, 4), *east, *north, *south])
    # Without walls: three cells each way, the cells four away are not learned.
    room = Maze.empty(9, 9, fill=OPEN, boundary=WALL, goals=[(8, 8)])
    known, changed = _sensed(room, (4, 4), "lidar")
    cross = [(4 + s * k, 4) for s in (1, -1) for k in (1, 2, 3)] + \
        [(4, 4 + s * k) for s in (1, -1) for k in (1, 2, 3)]
    _assert_learned_exactly(room, known, changed, [(4, 4), *cross])
    for far in ((8, 4), (0, 4), (4, 8), (4, 0)):
        assert UNKNOWN in [known.wall(far, d) for d in DIRECTION_ORDER], far


def test_unknown_sensing_is_an_error() -> None:
    corridor = Maze.empty(2, 1, fill=OPEN, boundary=WALL, goals=[(1, 0)])
    with pytest.raises(ValueError, match="unknown sensing 'sonar'"):
        sense(corridor, corridor.unknown_copy(), (0, 0), "sonar")  # type: ignore[arg-type]


def test_an_unreachable_goal_gets_one_answer_from_every_command(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``maze show``, ``explore`` and ``run`` say the same line and exit 1; the JSON says
    null (not -1 or 0)."""
    from mazebot.common.cli import main

    monkeypatch.chdir(tmp_path)
    maze = tmp_path / "walled.txt"
    maze.write_text("o---o---o\n| S |   |\no---o   o\n|     G |\no---o---o\n")
    said = f": {maze}: no path: the goal cannot be reached from the start"
    for argv, command in ((["maze", "show", str(maze)], "maze show"),
                          (["explore", "--maze", str(maze), "--json"], "explore"),
                          (["run", "--bus", "memory", "--maze", str(maze), "--out", "run",
                            "--record", "summary", "--no-figures"], "run")):
        assert main(argv) == 1, argv
        out, err = capsys.readouterr()
        assert err.strip().splitlines()[-1] == f"mazebot {command}{said}", err
        if command == "explore":
            assert json.loads(out)["optimal_moves"] is None
        if command == "run":  # --no-figures: the summary alone, and the line says so
            assert f"wrote       {tmp_path / 'run' / 'summary.json'}\n" in out, out
            assert not (tmp_path / "run" / "run.png").exists()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["optimal_moves"] is None and summary["outcome"] == "no_path"


def test_a_shipped_maze_is_named_on_the_command_line(capsys: pytest.CaptureFixture[str],
                                                     tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # no file called "seed" here
    assert cli(["--maze", "seed", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["moves"] == 30
