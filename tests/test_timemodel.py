"""The time model: its formulas, and the time-optimal search against every simple path on
small mazes."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import mazebot
from mazebot.common.grid import Grid, shortest_path
from mazebot.common.timemodel import ModelLimits, fastest, path_s, segment_s, turn_s

LIM = ModelLimits()


def test_segments_and_turns_follow_the_trapezoid() -> None:
    v, a = LIM.max_linear_mps, LIM.max_linear_accel_mps2
    assert segment_s(3.0, LIM) == pytest.approx(3.0 / v + v / a)
    short = v * v / a / 4  # the top speed is not reached: a triangle
    assert segment_s(short, LIM) == pytest.approx(2 * math.sqrt(short / a))
    w, al = LIM.max_angular_radps, LIM.max_angular_accel_radps2
    assert turn_s(math.pi, LIM) == pytest.approx(math.pi / w + w / al)
    assert turn_s(math.pi / 4, LIM) == pytest.approx(2 * math.sqrt(math.pi / 4 / al))
    # one segment of 3 cells, a quarter turn, one of 2
    path = [(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2)]
    assert path_s(path, LIM) == pytest.approx(
        segment_s(3, LIM) + turn_s(math.pi / 2, LIM) + segment_s(2, LIM))
    assert path_s(path, LIM, yaw0_rad=math.pi / 2) == pytest.approx(
        path_s(path, LIM) + turn_s(math.pi / 2, LIM))


def _every_path_time(maze: mazebot.Maze, *, diagonal: bool) -> float:
    """The least model time over every simple path start -> goal (exhaustive)."""
    grid = Grid.from_maze(maze, diagonal=diagonal, unknown_open=False)
    goals = set(maze.goals)
    best = math.inf
    stack = [[maze.start]]
    for _ in range(2_000_000):
        if not stack:
            return best
        path = stack.pop()
        if path[-1] in goals:
            best = min(best, path_s(path, LIM))
            continue
        for n, _ in grid.moves(path[-1]):
            if n not in path:
                stack.append([*path, n])
    raise AssertionError("the exhaustive search did not end")


@pytest.mark.parametrize("diagonal", [False, True])
def test_the_search_finds_the_least_time_of_every_path(diagonal: bool) -> None:
    for seed in range(6):
        maze = mazebot.generate_maze(4, 4, seed=seed, braid=0.6)
        f = fastest(maze, maze.start, maze.goals, LIM, diagonal=diagonal)
        assert f.path is not None and f.path[0] == maze.start and f.path[-1] in maze.goals
        assert f.time_s == pytest.approx(path_s(f.path, LIM)), "the path has its time"
        assert f.time_s == pytest.approx(_every_path_time(maze, diagonal=diagonal)), seed


def test_the_fastest_path_is_never_slower_than_the_fewest_cells() -> None:
    for seed in range(10):
        maze = mazebot.generate_maze(12, 12, seed=seed, braid=0.4)
        cells = shortest_path(maze, maze.start, maze.goals, unknown_open=False)
        assert cells is not None
        f = fastest(maze, maze.start, maze.goals, LIM)
        assert f.time_s <= path_s(cells, LIM) + 1e-9, seed
    seed_maze = mazebot.load_maze("seed")
    f = fastest(seed_maze, seed_maze.start, seed_maze.goals, LIM)
    assert f.path is not None and len(f.path) - 1 == 18, "the seed's optimum is also fastest"
    assert f.time_s == pytest.approx(98.288, abs=1e-3)


def test_the_model_takes_the_shipped_speed_run_limits() -> None:
    from mazebot.common.config import deploy_path, load_config
    from mazebot.services.controller.core import ControllerConfig

    cfg = load_config(deploy_path("controller.toml"), ControllerConfig)
    assert (LIM.max_linear_mps, LIM.max_angular_radps) == (cfg.max_linear_mps,
                                                           cfg.max_angular_radps)
    assert (LIM.max_linear_accel_mps2, LIM.max_angular_accel_radps2) == (
        cfg.speed.max_linear_accel_mps2, cfg.speed.max_angular_accel_radps2)


def test_a_grid_competition_reports_its_model_times() -> None:
    r = mazebot.explore("seed", planner="dstar", sensing="lidar", task="competition")
    assert r.objective == "cells" and r.optimal_model_s == pytest.approx(98.288, abs=1e-3)
    assert r.speed_run_model_s >= r.optimal_model_s
    assert r.search_model_s == pytest.approx(
        sum(r.phases[p]["model_s"] for p in ("search", "prove", "return")), abs=1e-2)


@pytest.mark.parametrize("diagonal", [False, True])
@pytest.mark.parametrize(("size", "braid"), [
    (8, 0.0), (8, 0.5), (16, 0.0), (16, 0.3),
    pytest.param(32, 0.0, marks=pytest.mark.slow), pytest.param(32, 0.5, marks=pytest.mark.slow)])
def test_the_time_objective_proves_and_drives_the_fastest_path(size: int, braid: float,
                                                               diagonal: bool) -> None:
    for seed in range(2 if size < 32 else 1):
        maze = mazebot.generate_maze(size, size, seed=seed, braid=braid)
        r = mazebot.explore(maze, planner="dstar", sensing="lidar", task="competition",
                            diagonal=diagonal, objective="time")
        assert r.reached and r.proven and r.objective == "time", (seed, r.status)
        best = fastest(maze, maze.start, maze.goals, LIM, diagonal=diagonal)
        assert path_s(r.speed_path, LIM) == pytest.approx(best.time_s, abs=1e-6), seed
        if size <= 16:
            cells = mazebot.explore(maze, planner="dstar", sensing="lidar",
                                    task="competition", diagonal=diagonal)
            assert path_s(r.speed_path, LIM) <= path_s(cells.speed_path, LIM) + 1e-9


def test_a_sweep_crosses_the_objectives() -> None:
    from mazebot.sweeps.spec import SweepSpec, run_list

    runs = run_list(SweepSpec(generate=(8, 8), seeds=[1], tasks=["reach", "competition"],
                              objectives=["cells", "time"]))
    assert [r.key.split("/")[3] for r in runs] == ["reach", "competition",
                                                   "competition-time"]


def test_the_stack_hands_the_objective_to_the_planner() -> None:
    from mazebot.services.launch.config import planner_flags, stack_config

    cfg = stack_config(task="competition", objective="time")
    assert planner_flags(cfg)[-2:] == ["--objective", "time"]
    assert "--objective" not in planner_flags(stack_config(task="competition"))
    with pytest.raises(mazebot.ConfigError, match="objective"):
        stack_config(objective="fastest")


def test_an_old_summary_is_read_without_its_bound(tmp_path: Path) -> None:
    """summary.json files from before the time model had speed_bound_s (no acceleration):
    read, that figure left out rather than taken for the model time."""
    import json

    r = mazebot.explore("seed", planner="dstar", sensing="lidar", task="competition",
                        objective="time")
    assert r.speed_run_model_s == pytest.approx(r.optimal_model_s), \
        "both first turns free: the optimal path shows no gap"
    from mazebot.services.launch.result import read_summary

    old = {"reached": True, "outcome": "reached", "traversed": [[0, 0]], "moves": 0,
           "shortest": [], "shortest_moves": 0, "optimal_moves": 18, "sim_time_s": 1.0,
           "wall_time_s": 1.0, "realtime_factor": 1.0, "collisions": 0,
           "cross_track_mean_m": 0.0, "cross_track_max_m": 0.0, "time_per_cell_mean_s": 0.0,
           "time_per_cell_max_s": 0.0, "planner": "dstar", "sensing": "lidar", "maze": "seed",
           "ticks": 1, "recording_complete": True, "messages": {}, "task": "competition",
           "speed_bound_s": 82.5}
    (tmp_path / "summary.json").write_text(json.dumps(old))
    assert read_summary(tmp_path).speed_run_model_s is None
