"""The tracker (waypoints, arrival, caching, events), driven without the bus; and a closed
loop with a point robot and cell sensing that must reproduce the grid explorer's traversal."""

from __future__ import annotations

import math

import pytest

from mazebot.common.maze import DIRECTION_ORDER, Maze
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import WALL, Odometry, WallMap
from mazebot.services.planner.explore import explore
from mazebot.services.planner.registry import PLANNERS, make_planner
from mazebot.services.planner.tracker import Tracker

SENSE_RADIUS_M = 0.15


def odom(k: int, x: float, y: float) -> Odometry:
    return Odometry(stamp_ns=k * 100_000_000, x_m=x, y_m=y, yaw_rad=0.0)


def sensed(true: Maze, known: Maze, cells: list[tuple[int, int]], version: int) -> WallMap:
    for c in cells:
        for d in DIRECTION_ORDER:
            known.set_wall(c, d, true.wall(c, d))
    return known.to_wallmap(stamp_ns=0, version=version, sensing="cell")


def test_waypoint_is_the_cell_centre_until_reached_then_the_next_cell() -> None:
    true = load_maze()
    known = true.unknown_copy()
    t = Tracker(true, make_planner("seed"))
    t.update_map(sensed(true, known, [(0, 0)], 1))
    off = t.step(odom(0, 0.3, 0.5)).plan
    assert off.cell == (0, 0) and off.status == "exploring"
    assert (off.next_x_m, off.next_y_m) == (0.5, 0.5)
    assert off.path[0] == (0, 0) and off.path[-1] == (4, 4)
    at = t.step(odom(1, 0.45, 0.5)).plan  # within 0.1 m of the centre
    assert at.arrived == (0, 0)
    assert (at.next_x_m, at.next_y_m) == (1.5, 0.5)


def test_plans_are_cached_until_the_cell_or_the_map_version_changes() -> None:
    true = load_maze()
    known = true.unknown_copy()
    t = Tracker(true, make_planner("astar"))
    t.update_map(sensed(true, known, [(0, 0)], 1))
    for k in range(5):
        t.step(odom(k, 0.5 + 0.05 * k, 0.5))
    assert t.replans == 1
    assert not t.update_map(known.to_wallmap(stamp_ns=0, version=1))
    t.step(odom(6, 0.7, 0.5))
    assert t.replans == 1
    t.update_map(sensed(true, known, [(1, 0)], 2))
    t.step(odom(7, 0.7, 0.5))
    assert t.replans == 2
    t.step(odom(8, 1.2, 0.5))  # entered (1, 0)
    assert t.replans == 3


def test_back_to_the_centre_when_path1_changes_past_the_centre() -> None:
    m = Maze.empty(3, 3, fill=0, boundary=WALL, goals=[(2, 2)])
    t = Tracker(m, make_planner("seed"))
    t.update_map(m.to_wallmap(stamp_ns=0, version=1))
    first = t.step(odom(0, 0.5, 0.5)).plan
    assert first.path[1] == (1, 0)
    assert (first.next_x_m, first.next_y_m) == (1.5, 0.5)
    past = t.step(odom(1, 0.7, 0.5)).plan  # past the centre, still in (0, 0)
    assert (past.next_x_m, past.next_y_m) == (1.5, 0.5)
    m.set_wall((0, 0), "E", WALL)  # a wall found ahead: path[1] becomes (0, 1)
    assert t.update_map(m.to_wallmap(stamp_ns=0, version=2))
    back = t.step(odom(2, 0.7, 0.5))
    assert back.plan.path[1] == (0, 1)
    assert (back.plan.next_x_m, back.plan.next_y_m) == (0.5, 0.5), "must go back to the centre"
    again = t.step(odom(3, 0.52, 0.5)).plan
    assert (again.next_x_m, again.next_y_m) == (0.5, 1.5)


def test_goal_reached_and_no_path_raise_one_event_each() -> None:
    m = Maze.empty(2, 1, fill=0, boundary=WALL, goals=[(1, 0)])
    t = Tracker(m, make_planner("dstar"))
    t.update_map(m.to_wallmap(stamp_ns=0, version=1))
    assert t.step(odom(0, 1.2, 0.5)).plan.status == "exploring"  # in the goal, not at centre
    out = t.step(odom(1, 1.5, 0.5))
    assert out.plan.status == "reached" and out.plan.path == [(1, 0)]
    assert [e.kind for e in out.events] == ["goal_reached"]
    assert t.step(odom(2, 1.5, 0.5)).events == []

    m2 = Maze.empty(2, 1, fill=0, boundary=WALL, goals=[(1, 0)])
    m2.set_wall((0, 0), "E", WALL)
    t2 = Tracker(m2, make_planner("seed"))
    t2.update_map(m2.to_wallmap(stamp_ns=0, version=1))
    out = t2.step(odom(0, 0.3, 0.5))
    assert out.plan.status == "no_path" and out.plan.path == []
    assert (out.plan.next_x_m, out.plan.next_y_m) == (0.5, 0.5)
    assert [e.kind for e in out.events] == ["no_path"]
    assert "no path from cell (0, 0)" in out.events[0].message
    assert t2.step(odom(1, 0.5, 0.5)).events == []


def test_a_wall_map_of_another_size_is_refused() -> None:
    t = Tracker(load_maze(), make_planner("seed"))
    with pytest.raises(ValueError, match="wall map is 3x3, the maze is 6x8"):
        t.update_map(Maze.empty(3, 3).to_wallmap(stamp_ns=0, version=1))


def closed_loop(true: Maze, name: str, *, diagonal: bool = False, speed_m: float = 0.07,
                max_ticks: int = 5000) -> tuple[list[tuple[int, int]], str]:
    """Point robot moving ``speed_m`` per tick towards the waypoint; cell sensing within
    0.15 m of a cell centre (range_detect's rule). Returns (traversal, final status)."""
    known = true.unknown_copy()
    t = Tracker(true, make_planner(name, diagonal=diagonal))
    x, y = true.cell_center(true.start)
    version = 0
    traversal: list[tuple[int, int]] = []
    status = "exploring"
    for k in range(max_ticks):
        c = true.cell_at(x, y)
        cx, cy = true.cell_center(c)
        if math.hypot(x - cx, y - cy) <= SENSE_RADIUS_M and \
                any(known.wall(c, d) != true.wall(c, d) for d in DIRECTION_ORDER):
            version += 1
            sensed(true, known, [c], version)
        t.update_map(known.to_wallmap(stamp_ns=0, version=version))
        plan = t.step(odom(k, x, y)).plan
        if not traversal or traversal[-1] != plan.arrived:
            traversal.append(plan.arrived)
        status = plan.status
        if status != "exploring":
            break
        # Never through a wall: the segment to the waypoint stays in open cells.
        dx, dy = plan.next_x_m - x, plan.next_y_m - y
        d = math.hypot(dx, dy)
        if d > 1e-12:
            s = min(speed_m, d) / d
            nx, ny = x + dx * s, y + dy * s
            a, b = true.cell_at(x, y), true.cell_at(nx, ny)
            if a != b and abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1:
                dirs = {(1, 0): "E", (0, 1): "N", (-1, 0): "W", (0, -1): "S"}
                assert true.wall(a, dirs[(b[0] - a[0], b[1] - a[1])]) != WALL, (k, a, b)
            x, y = nx, ny
    return traversal, status


def test_closed_loop_reproduces_the_seed_traversal() -> None:
    true = load_maze()
    traversal, status = closed_loop(true, "seed")
    assert status == "reached"
    assert traversal == explore(true, make_planner("seed"), sensing="cell").traversed
    assert len(traversal) - 1 == 30


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_closed_loop_matches_the_explorer_on_a_generated_maze(name: str) -> None:
    true = generate(8, 8, seed=11, braid=0.5)
    traversal, status = closed_loop(true, name)
    assert status == "reached"
    assert traversal == explore(true, make_planner(name), sensing="cell").traversed


def test_closed_loop_with_diagonal_moves_reaches_the_goal() -> None:
    traversal, status = closed_loop(load_maze(), "astar", diagonal=True)
    assert status == "reached" and traversal[-1] == (4, 4)


@pytest.mark.parametrize("objective", ["cells", "time"])
def test_with_the_time_objective_a_known_straight_is_driven_to_its_end(objective: str) -> None:
    """The waypoint is the far end of the straight over known-open edges (the robot does
    not slow at each centre); with the cells objective, the next cell as ever. Arrivals
    still come cell by cell."""
    from mazebot.common.mazeio import parse_ascii
    from mazebot.services.planner.competition import Competition

    true = parse_ascii("o---o---o---o---o---o\n| S               G |\no---o---o---o---o---o\n")
    planner = make_planner("dstar")
    mission = Competition(planner, start=true.start, goals=true.goals,
                          objective=objective)  # type: ignore[arg-type]
    t = Tracker(true, planner, mission=mission)
    t.update_map(sensed(true, true.unknown_copy(), list(true.cells()), 1))
    at = t.step(odom(0, 0.5, 0.5)).plan  # on the start cell's centre
    far = (4.5, 0.5) if objective == "time" else (1.5, 0.5)
    assert (at.next_x_m, at.next_y_m) == far, at
    passing = t.step(odom(1, 1.2, 0.5)).plan  # in the next cell, short of its centre
    assert (passing.next_x_m, passing.next_y_m) == (far if objective == "time" else
                                                   (1.5, 0.5)), passing
    through = t.step(odom(2, 1.52, 0.51)).plan
    assert through.arrived == (1, 0), "the centre passed is an arrival"
