"""A fleet on the grid: the shared map, the start placement, head-on meetings in one-wide
corridors, a stalled robot, the tasks, and the CLI's and the sweep's fleets."""

from __future__ import annotations

import json
import statistics

import pytest

import mazebot
from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.mazeio import parse_ascii
from mazebot.common.messages import OPEN, UNKNOWN, WALL
from mazebot.services.planner import fleet as F
from mazebot.services.planner.registry import make_planner


def _dstars(n: int) -> list[object]:
    return [make_planner("dstar") for _ in range(n)]


def test_merging_keeps_what_is_known_and_counts_disagreements() -> None:
    shared = Maze.empty(3, 3)
    seen = Maze.empty(3, 3)
    seen.set_wall((0, 0), "E", OPEN)
    seen.set_wall((1, 1), "N", WALL)
    assert F.merge_walls(shared, seen) == (2, 0)
    other = Maze.empty(3, 3)
    other.set_wall((0, 0), "E", WALL)  # disagrees with what is known
    other.set_wall((2, 2), "S", OPEN)
    assert F.merge_walls(shared, other) == (1, 1)
    assert shared.wall((0, 0), "E") == OPEN, "a conflict is counted, not resolved"
    assert shared.wall((2, 2), "S") == OPEN and shared.wall((2, 0), "N") == UNKNOWN


def test_robots_start_on_the_start_then_the_cells_nearest_to_it() -> None:
    seed = mazebot.load_maze("seed")
    cells = F.start_cells(seed, 4)
    assert cells[0] == seed.start and len(set(cells)) == 4
    with pytest.raises(ConfigError, match=r"--robots: 17 is not in 1\.\.16"):
        F.start_cells(seed, 17)
    assert F.parse_starts("0,0; 1,0", maze=seed) == [(0, 0), (1, 0)]
    with pytest.raises(ConfigError, match=r"--starts: \(9,9\) is outside the 6x8 maze"):
        F.parse_starts("9,9", maze=seed)


#: A corridor one robot wide with one side pocket: two robots that want each other's
#: cells meet head on; the one that can get off the other's way (into the pocket) yields.
CORRIDOR = """\
o---o---o---o---o---o
|   |   |   |   |   |
o---o---o   o---o---o
| S               G |
o---o---o---o---o---o
"""


def test_a_head_on_meeting_in_a_corridor_is_resolved_without_contact() -> None:
    maze = parse_ascii(CORRIDOR)
    robots = [F._Robot(0, (1, 0), make_planner("dstar")),
              F._Robot(1, (3, 0), make_planner("dstar"))]
    targets = {0: (4, 0), 1: (0, 0)}
    res = F.Reservations()
    res.here = {r.k: r.cell for r in robots}
    meetings = 0
    for _ in range(12):
        paths = {r.k: maze.shortest_path(r.cell, [targets[r.k]]) or [] for r in robots
                 if r.cell != targets[r.k]}
        if not paths:
            break
        _, head_on = F._move(robots, paths, res, maze)
        meetings += head_on
        assert len({r.cell for r in robots}) == 2, "two robots in one cell"
    assert [r.cell for r in robots] == [(4, 0), (0, 0)], "both got through"
    # bot2 could only back off along bot1's way (a dead end behind it): bot1, which can
    # step off bot2's way, yields instead, into the pocket.
    assert meetings >= 1 and robots[0].yields >= 1, "a yield resolved the meeting"
    assert (2, 1) in robots[0].traversed, "bot1 waited in the pocket"


def test_two_robots_meeting_head_on_in_the_whole_run_finish_with_no_contact() -> None:
    maze = parse_ascii(CORRIDOR)
    r = F.explore_fleet(maze, _dstars(2), sensing="cell", task="map",
                        starts=[(0, 0), (4, 0)])
    assert r.done and r.robot_contacts == 0, r


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 4])
def test_a_fleet_maps_in_fewer_rounds_and_proves_the_optimum(n: int) -> None:
    mazes = [mazebot.generate_maze(12, 12, seed=s, braid=0.3) for s in range(4)]
    one = [F.explore_fleet(m, _dstars(1), task="map") for m in mazes]
    many = [F.explore_fleet(m, _dstars(n), task="map") for m in mazes]
    assert all(r.done and r.robot_contacts == 0 for r in one + many)
    ratio = statistics.median(r.rounds for r in many) / statistics.median(r.rounds for r in one)
    assert ratio <= {2: 0.7, 4: 0.5}[n], ratio
    for m in mazes:
        c = F.explore_fleet(m, _dstars(n), task="competition")
        assert c.done and c.proven and c.speed_moves == c.optimal_moves, c
        assert list(c.phases) == ["search", "prove", "return", "speed_run"], c.phases
        assert c.robot_contacts == 0


def test_a_stalled_robot_is_planned_around_and_the_rest_finish() -> None:
    maze = mazebot.generate_maze(10, 10, seed=2, braid=0.5)
    r = F.explore_fleet(maze, _dstars(3), task="map", stall={1: 5})
    assert r.done and r.robot_contacts == 0, r.status
    stalled = r.per_robot[1]
    assert stalled.stalled and stalled.moves <= 5
    assert r.per_robot[0].moves > 5 and r.per_robot[2].moves > 5


def test_reach_ends_when_any_robot_is_at_the_goal() -> None:
    r = mazebot.explore_fleet("seed", robots=2, task="reach")
    assert r.done and r.robot in ("bot1", "bot2")
    winner = next(b for b in r.per_robot if b.name == r.robot)
    assert winner.traversed[-1] in mazebot.load_maze("seed").goals


def test_explore_cli_runs_a_fleet_and_prints_its_rounds(
        capsys: pytest.CaptureFixture[str]) -> None:
    from mazebot.common.cli import main

    assert main(["explore", "--robots", "2", "--task", "map", "--sensing", "lidar",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["robots"] == 2 and out["rounds"] > 0 and out["status"] == "done"
    assert [b["name"] for b in out["per_robot"]] == ["bot1", "bot2"]
    assert main(["explore", "--robots", "2", "--diagonal"]) == 2
    assert capsys.readouterr().err.strip() == \
        "mazebot explore: error: --diagonal: a fleet moves on the four neighbours only"


def test_a_sweep_takes_fleet_sizes(tmp_path: object) -> None:
    from pathlib import Path

    result = mazebot.sweep(generate="8x8", seeds="1-2", braid=0.3, robots=[1, 2],
                           tasks=["map"], out=Path(str(tmp_path)) / "sw", jobs=1)
    keys = [r.key for r in result.rows]
    assert "gen-8x8-s1-b0.3/dstar-x2/lidar/map/orth/grid/0" in keys, keys
    assert all(r.rounds and r.robot_contacts == 0 and r.reached for r in result.rows)
    assert {g["robots"] for g in result.groups} == {1, 2}


def test_a_replica_drops_a_malformed_input_at_the_bus_edge_and_goes_on() -> None:
    """A fleet planner hears every robot: a payload on another robot's key that does not
    decode is counted and dropped by the bus, as any service's input; the tick is answered
    once the well-formed inputs are in."""
    from mazebot.common import topics as T
    from mazebot.common.membus import MemoryBus, MemoryRouter
    from mazebot.common.messages import Odometry, encode
    from mazebot.services.planner.fleetdrive import FleetDrive
    from mazebot.services.planner.fleetnode import FleetPlanner

    maze = parse_ascii(CORRIDOR)
    starts = [(0, 0), (4, 0)]
    router = MemoryRouter()
    bus = MemoryBus(router, "planner", namespace="bot1")
    plans: list[bytes] = []
    bus.subscribe_raw(T.PLANNER.key("bot1"), lambda _k, data, _ts: plans.append(data))
    replica = FleetPlanner(bus, FleetDrive(maze, _dstars(2), starts, task="map"), 0)
    replica.start()
    router.put(T.ODOM.key("bot2"), b'{"stamp_ns": "not a stamp"}')
    assert bus.rejected["odom"] == 1 and not plans
    for k, (ns, cell) in enumerate(zip(("bot1", "bot2"), starts, strict=True)):
        x, y = maze.cell_center(cell)
        router.put(T.ODOM.key(ns), encode(Odometry(stamp_ns=0, x_m=x, y_m=y, yaw_rad=0.0)))
        router.put(T.OBSTACLES.key(ns), encode(maze.unknown_copy().to_wallmap(
            stamp_ns=0, version=k)))
    assert len(plans) == 1, "tick 0 answered once both robots' inputs came"
