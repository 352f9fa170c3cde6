"""The competition task: search, prove, return, speed run, on the grid (every planner, plugins
included, against an independent BFS on the whole maze), in the physics pipeline (in memory),
the speed run's segment follower, and planner plugins found through their entry point."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from collections import deque
from pathlib import Path

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import parse_ascii
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.services.controller.profile import ProfileConfig, SegmentFollower
from mazebot.services.launch.config import load_stack_config
from mazebot.services.launch.monitor import StackRun
from mazebot.services.planner.base import Planner
from mazebot.services.planner.competition import prove_state, segments
from mazebot.services.planner.explore import explore
from mazebot.services.planner.registry import BUILTIN, make_planner
from tests.helpers import mazebot_cmd, python_env
from tests.unicycle import Unicycle

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "straight_planner"


def _example_planner() -> type[Planner]:
    spec = importlib.util.spec_from_file_location(
        "mazebot_straight_planner", EXAMPLE / "mazebot_straight_planner.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.StraightPlanner  # type: ignore[no-any-return]


PLANNER_CLASSES: dict[str, type[Planner]] = {**BUILTIN, "straight": _example_planner()}


def bfs_moves(maze: Maze) -> int:
    """Moves of the shortest start -> goal path in the true maze (-1: none), written here
    apart from the product's searches."""
    dist = {maze.start: 0}
    queue = deque([maze.start])
    while queue:
        c = queue.popleft()
        if c in maze.goals:
            return dist[c]
        for d, (dx, dy) in (("E", (1, 0)), ("N", (0, 1)), ("W", (-1, 0)), ("S", (0, -1))):
            n = (c[0] + dx, c[1] + dy)
            if maze.wall(c, d) == OPEN and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return -1


def assert_valid_walk(maze: Maze, cells: list[Cell]) -> None:
    for a, b in zip(cells, cells[1:], strict=False):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1, f"{a} -> {b} is not a 4-move"
        d = {(1, 0): "E", (0, 1): "N", (-1, 0): "W", (0, -1): "S"}[(b[0] - a[0], b[1] - a[1])]
        assert maze.wall(a, d) == OPEN, f"{a} -> {b} goes through a wall"


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(size=st.sampled_from([8, 10, 12, 16, 20]), braid=st.sampled_from([0.0, 0.5, 1.0]),
       seed=st.integers(0, 10_000), name=st.sampled_from(sorted(PLANNER_CLASSES)),
       sensing=st.sampled_from(["cell", "lidar"]))
def test_every_planner_proves_the_path_and_speed_runs_the_true_shortest(
        size: int, braid: float, seed: int, name: str, sensing: str) -> None:
    maze = generate(size, size, seed=seed, braid=braid)
    r = explore(maze, PLANNER_CLASSES[name](), sensing=sensing,  # type: ignore[arg-type]
                task="competition")
    assert r.status == "reached" and r.proven, (r.status, r.phases)
    assert r.speed_moves == bfs_moves(maze) == r.optimal_moves
    assert r.speed_path[0] == maze.start and r.speed_path[-1] in maze.goals
    assert_valid_walk(maze, r.speed_path)
    assert_valid_walk(maze, r.traversed)
    assert sum(int(p["moves"]) for p in r.phases.values()) == r.moves
    assert r.phases["speed_run"]["moves"] == r.speed_moves


def test_a_32x32_maze_is_proven_with_the_true_shortest_speed_run() -> None:
    maze = generate(32, 32, seed=7, braid=0.5)
    r = explore(maze, make_planner("dstar"), sensing="lidar", task="competition")
    assert r.proven and r.speed_moves == bfs_moves(maze)


def test_the_proof_needs_the_known_open_path_as_short_as_the_free_space_one() -> None:
    known = Maze.empty(2, 2, fill=UNKNOWN, boundary=WALL, goals=[(1, 1)])
    p = prove_state(known, (0, 0), [(1, 1)])
    assert (p.free_moves, p.known_moves, p.proven) == (2, -1, False)
    assert len(p.candidates) == 4  # all four inner edges lie on a 2-move free-space path
    known.set_wall((0, 0), "E", OPEN)
    known.set_wall((1, 0), "N", OPEN)
    p = prove_state(known, (0, 0), [(1, 1)])
    # (0,0) -> (1,0) -> (1,1) is known open, and nothing unknown can beat 2 moves.
    assert (p.free_moves, p.known_moves, p.proven) == (2, 2, True)
    known.set_wall((1, 0), "N", WALL)
    p = prove_state(known, (0, 0), [(1, 1)])
    assert not p.proven and p.free_moves == 2
    # only the west route's two unknown edges could still give 2 moves
    assert sorted(p.candidates) == [((0, 0), (0, 1)), ((0, 1), (1, 1))]
    line = prove_state(known, (0, 0), [(1, 1)], strategy="line")
    assert sorted(line.candidates) == sorted(p.candidates)


def test_a_goal_walled_off_ends_with_no_path() -> None:
    maze = Maze.empty(4, 4, fill=OPEN, boundary=WALL, goals=[(3, 3)])
    maze.set_wall((3, 3), "W", WALL)
    maze.set_wall((3, 3), "S", WALL)
    r = explore(maze, make_planner("floodfill"), sensing="cell", task="competition")
    assert r.status == "no_path" and not r.reached and not r.proven


def test_segments_merge_straight_and_diagonal_runs() -> None:
    path = [(0, 0), (1, 0), (2, 0), (2, 1), (3, 2), (4, 3), (4, 4)]
    assert segments(path) == [(0, 0), (2, 0), (2, 1), (4, 3), (4, 4)]
    assert segments([(0, 0)]) == [(0, 0)]


def test_segment_follower_turns_in_place_then_drives_a_trapezoid_and_stops_at_the_end() -> None:
    cfg = ProfileConfig()
    f = SegmentFollower(cfg, max_linear_mps=0.22, max_angular_radps=2.84)
    robot = Unicycle(x_m=0.5, y_m=0.5, yaw_rad=math.pi / 2)
    a, b = (0.5, 0.5), (3.5, 0.5)
    dt = 0.1
    vs: list[float] = []
    ws: list[float] = []
    moved_while_turning = 0.0
    for _ in range(400):
        v, w, mode, _, _ = f.step(a, b, (robot.x_m, robot.y_m, robot.yaw_rad), dt)
        if mode == "hold":
            break
        if mode == "turn":
            moved_while_turning += abs(v)
        vs.append(v)
        ws.append(w)
        robot.step(v, w, dt)
    else:
        pytest.fail("the follower did not finish the 3 m segment within 40 s")
    assert moved_while_turning == 0.0, "it drove before facing the segment"
    assert max(vs) <= 0.22 + 1e-9 and max(abs(w) for w in ws) <= 2.84 + 1e-9
    for prev, cur in zip([0.0, *vs], vs, strict=False):
        assert cur - prev <= cfg.max_linear_accel_mps2 * dt + 1e-9, "accelerated too hard"
    assert math.hypot(robot.x_m - b[0], robot.y_m - b[1]) < 0.03
    assert abs(robot.y_m - 0.5) < 0.02
    bound = 3.0 / 0.22 + (math.pi / 2) / 2.84
    assert len(vs) * dt <= 1.2 * bound, f"{len(vs) * dt:.1f} s for a bound of {bound:.1f} s"


SMALL = """\
o---o---o---o---o
|           | G |
o   o---o   o   o
|   |           |
o   o   o---o   o
|       |       |
o---o   o   o---o
| S             |
o---o---o---o---o
"""


@pytest.mark.slow
def test_physics_competition_run_is_proven_without_contact_and_speed_runs_the_optimum(
        tmp_path: Path) -> None:
    maze_file = tmp_path / "small.txt"
    maze_file.write_text(SMALL)
    cfg = msgspec.structs.replace(load_stack_config(None), task="competition",
                                  planner="dstar", sensing="lidar", maze=str(maze_file),
                                  router="auto", timeout_s=120)
    stack = StackRun(cfg, tmp_path / "run", quiet=True, bus="memory")
    outcome = stack.execute()
    s = stack.finish(figures=False).as_dict()
    assert outcome == "reached", stack.progress.message
    assert s["proven"] and s["collisions"] == 0 and s["task"] == "competition"
    true = parse_ascii(SMALL)
    assert s["speed_moves"] == bfs_moves(true) == s["optimal_moves"] == 6
    assert_valid_walk(true, [tuple(c) for c in s["speed_path"]])  # type: ignore[misc]
    assert list(s["phases"]) == ["search", "prove", "return", "speed_run"]
    assert s["phases"]["speed_run"]["sim_s"] == s["speed_run_s"] > 0
    assert 0 < s["speed_ratio"] <= 1.2, s["speed_ratio"]
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["speed_path"] == s["speed_path"]
    kinds = [e.kind for e in stack_events(tmp_path / "run")]
    assert kinds.count("phase") >= 3 and kinds.count("goal_reached") == 1


def stack_events(run: Path) -> list:  # type: ignore[type-arg]
    from mazebot.services.launch.summary import read_run

    return read_run([run / "run.mcap"], "bot").events


def test_a_plugin_planner_is_found_by_its_entry_point_and_a_broken_one_is_skipped(
        tmp_path: Path) -> None:
    # An installed distribution is a .dist-info folder on sys.path: the same lookup as pip's.
    dist = tmp_path / "mazebot_straight_planner-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mazebot-straight-planner\n"
                                   "Version: 0.1.0\n")
    (dist / "entry_points.txt").write_text(
        "[mazebot.planners]\nstraight = mazebot_straight_planner:StraightPlanner\n"
        "broken = no_such_module_here:Planner\n")
    env = python_env()
    env["PYTHONPATH"] = f"{tmp_path}:{EXAMPLE}:" + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [*mazebot_cmd(), "explore", "--planner", "straight", "--task", "competition",
         "--sensing", "lidar", "--json"], capture_output=True, text=True, env=env,
        timeout=60, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["planner"] == "straight" and out["proven"] is True
    assert out["speed_moves"] == out["optimal_moves"] == 18
    assert "planner plugin broken" in proc.stderr and "failed to load" in proc.stderr
    bad = subprocess.run([*mazebot_cmd(), "explore", "--planner", "nosuch"],
                         capture_output=True, text=True, env=env, timeout=60, cwd=tmp_path)
    assert bad.returncode == 2 and "unknown planner 'nosuch'" in bad.stderr
    assert "straight" in bad.stderr


def test_reach_stays_the_default_task() -> None:
    from mazebot.common.mazeio import load_maze

    r = explore(load_maze(None), make_planner("seed"))
    assert r.task == "reach" and r.moves == 30 and r.shortest_moves == 18
    assert sys.modules.get("mazebot.services.planner.competition") is not None
