"""``mazebot explore``: the report's numbers through the command, JSON output, exit codes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from common.mazeio import save_maze
from services.planner.explore import cli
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
    assert "goal not reached (no_path)" in done.stderr


def test_explore_bad_maze_file_is_an_error_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("hello\n")
    assert cli(["--maze", str(bad)]) == 2
    assert "bad.txt" in capsys.readouterr().err
