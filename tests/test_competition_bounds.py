"""``mazebot bench competition_bounds`` measures the benchmark's own runs, and its rollout
oracle is a policy improvement: never worse than the run it rolls out."""

from __future__ import annotations

import pytest

from mazebot.bench import competition_bounds as B
from mazebot.common.mazegen import generate
from mazebot.services.planner.explore import explore
from mazebot.services.planner.registry import make_planner

MAZES = [generate(8, 8, seed=s, braid=0.5) for s in range(4)]


@pytest.mark.parametrize("planner,strategy", [("astar", "home"), ("floodfill", "line")])
def test_a_run_counts_the_moves_the_explorer_counts(planner: str, strategy: str) -> None:
    for maze in MAZES:
        r = explore(maze, make_planner(planner), sensing="lidar", task="competition",
                    strategy=strategy)
        want = sum(int(r.phases[p]["moves"]) for p in ("search", "prove", "return"))
        assert B.drive(B.Run.begin(maze, planner, strategy)) == want, maze.name


def test_a_rollout_leaves_the_run_it_forks_unchanged() -> None:
    maze = MAZES[0]
    run = B.Run.begin(maze)
    B.rollout_totals(run, B.known_moves(run.known, run.cell))
    assert run.moves == 0 and run.cell == maze.start
    assert B.drive(run) == B.drive(B.Run.begin(maze))


@pytest.mark.parametrize("phase,ties_only", [("search", True), ("search", False),
                                             ("prove", False)])
def test_the_oracle_is_never_worse_than_the_run_it_rolls_out(phase: str,
                                                             ties_only: bool) -> None:
    better = 0
    for maze in MAZES if ties_only else MAZES[2:]:
        optimal = B.optimal_moves(maze)
        base = B.checked(B.Run.begin(maze), optimal)
        best = B.checked(B.Run.begin(maze), optimal, B.oracle(phase, ties_only=ties_only))
        assert best <= base, (maze.name, best, base)
        better += best < base
    if phase == "search" and not ties_only:
        assert better > 0, "reading the true maze never found a shorter run"


def test_every_tie_rule_runs_to_a_proven_optimum() -> None:
    for name, pick in B.RULES.items():
        for maze in MAZES[:2]:
            assert B.checked(B.Run.begin(maze), B.optimal_moves(maze), B.tie_rule(pick)) > 0, name


def test_a_run_sensing_scans_sees_beyond_its_cell_and_ends_proven() -> None:
    maze = MAZES[1]
    scans = B.scan_table(maze)  # raises if a scan decided an edge wrongly
    run = B.Run.begin(maze, scans=scans)
    assert run.known.known_count() > 4, "a scan from the start saw only its own cell"
    assert B.checked(run, B.optimal_moves(maze)) > 0
