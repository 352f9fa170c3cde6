"""A fleet in physics: robots in one pybullet world, each with its own range detection and
controller under its own namespace, driven round by round by the coordinator; no contact,
no wall touched, a head-on meeting in a corridor, a planner that dies mid-run."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

import mazebot
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.mazeio import parse_ascii
from mazebot.common.recording import read_bag
from mazebot.services.launch.fleetrun import run_fleet
from mazebot.services.recorder.fleetreplay import replay_fleet_planner
from tests.test_fleet import CORRIDOR


@pytest.mark.slow
def test_two_robots_map_a_maze_without_contact_or_collision(tmp_path: Path) -> None:
    maze = mazebot.generate_maze(4, 4, seed=3, braid=0.3)
    r = mazebot.run_fleet(maze, robots=2, task="map", sensing="lidar", timeout_s=120,
                          out=tmp_path, record="full")
    assert r.done and r.status == "done", r.status
    assert r.fleet.known_edges == r.fleet.reachable_edges, "every reachable edge known"
    assert r.robot_contacts == 0 and r.collisions == 0, r.per_robot
    assert [p.name for p in r.per_robot] == ["bot1", "bot2"]
    assert all(p.moves > 0 and p.distance_m > 0.5 * p.moves for p in r.per_robot), \
        "each robot drove its own moves in the world"
    assert r.sim_time_s > 0 and r.rounds == r.fleet.rounds
    # summary.json is the result, field for field; run.png is drawn.
    assert msgspec.json.decode((tmp_path / "summary.json").read_bytes(),
                               type=mazebot.FleetRunResult) == r
    assert (tmp_path / "run.png").stat().st_size > 10_000
    # Its Foxglove layout names only channels the recording has: the maze, each robot's.
    layout = json.loads((tmp_path / "foxglove-layout.json").read_text())
    channels = {c.topic for c in read_bag(tmp_path / "run.mcap").channels.values()}
    shown = set(layout["configById"]["3D!maze"]["topics"])
    assert {"bot1/foxglove/robot", "bot2/foxglove/scan", "fleet/foxglove/walls"} <= shown
    assert shown <= channels, shown - channels
    # One recording holds every robot: each robot's odometry of every tick, once, and its
    # planner's and controller's answers.
    ticks: dict[str, list[int]] = {"bot1": [], "bot2": []}
    answers: dict[str, int] = {"bot1": 0, "bot2": 0}
    for m in mazebot.read_recording(tmp_path / "run.mcap"):
        robot, _, what = m.key.partition("/")
        if what == "odom":
            ticks[robot].append(m.message.stamp_ns // 100_000_000)
        elif what.startswith(("planner", "cmd_vel")):
            answers[robot] += 1
    for robot, seen in ticks.items():
        # (a tick re-sent while the run stops is recorded again, as it was published)
        assert seen == sorted(seen) and sorted(set(seen)) == list(range(len(set(seen)))), \
            f"{robot}: every tick's odometry, in order"
        assert len(set(seen)) >= r.sim_time_s * 10, robot
        assert answers[robot] >= 2 * (len(set(seen)) - 2), f"{robot}: plans and commands"
    # Replayed offline into a fresh replica of each robot's planner: the same plans, byte
    # for byte.
    for robot in ("bot1", "bot2"):
        rep = replay_fleet_planner(tmp_path / "run.mcap", robot)
        # (the last tick may be answered after the recorder stopped: at most that one)
        assert rep.same and rep.recorded > 100 and rep.beyond_recording <= 1, rep
    with pytest.raises(MazebotError, match=r"--robot bot9: not a robot of .*bot1, bot2"):
        replay_fleet_planner(tmp_path / "run.mcap", "bot9")


@pytest.mark.slow
def test_robots_cross_in_a_one_wide_corridor_without_touching() -> None:
    """bot2 finds the goal at the corridor's end; bot1, nearer the start, returns and runs
    the proven path down the corridor while bot2 waits in the pocket, off its way."""
    maze = parse_ascii(CORRIDOR)
    r = run_fleet(maze, robots=2, task="competition", sensing="lidar",
                  starts=[(1, 0), (3, 0)], timeout_s=120)
    assert r.done and r.fleet.proven and r.fleet.robot == "bot1", r.status
    bot1, bot2 = (p.traversed for p in r.fleet.per_robot)
    assert bot1[-5:] == [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)], "bot1's speed run"
    assert (4, 0) in bot2 and bot2[-1] == (2, 1), "bot2 went to the goal, then the pocket"
    assert r.robot_contacts == 0 and r.collisions == 0, r.per_robot


@pytest.mark.slow
def test_a_planner_that_dies_mid_run_loses_its_robot_and_the_rest_finish() -> None:
    maze = mazebot.generate_maze(4, 4, seed=3, braid=0.3)
    r = run_fleet(maze, robots=3, task="map", sensing="lidar", halt={"bot2": 5.0},
                  lost_after_s=10.0, absent_s=1.0, timeout_s=120)
    assert r.lost == ["bot2"] and [p.lost for p in r.per_robot] == [False, True, False]
    assert r.done, r.status
    assert r.robot_contacts == 0 and r.collisions == 0


@pytest.mark.slow
def test_a_competition_fleet_proves_the_optimum_and_one_robot_runs_it() -> None:
    maze = mazebot.generate_maze(4, 4, seed=5, braid=0.3)
    r = run_fleet(maze, robots=2, task="competition", sensing="lidar", timeout_s=120)
    assert r.done and r.fleet.proven, r.status
    assert r.fleet.speed_moves == r.fleet.optimal_moves
    assert r.fleet.robot in ("bot1", "bot2")
    assert r.robot_contacts == 0 and r.collisions == 0


def test_bad_fleet_arguments_are_one_line_errors() -> None:
    maze = mazebot.load_maze("seed")
    with pytest.raises(ConfigError, match=r"--task: 'fly' is not one of"):
        run_fleet(maze, robots=2, task="fly")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"--robots: 17 is not in 1\.\.16"):
        run_fleet(maze, robots=17)


@pytest.mark.slow
def test_a_physics_sweep_runs_fleets_and_a_fleet_run_is_the_same_run_every_time(
        tmp_path: Path) -> None:
    """The sweep's run of a maze and a run of it here: the same run (the replicas answer
    each tick of the fleet whole, in robot order, whatever order the robots' threads bring
    it in)."""
    result = mazebot.sweep(generate="4x4", seeds="3", braid=0.3, robots=[2], tasks=["map"],
                           level="physics", out=tmp_path / "sw", jobs=1)
    [row] = result.rows
    again = run_fleet(mazebot.generate_maze(4, 4, seed=3, braid=0.3), robots=2, task="map",
                      sensing="lidar", timeout_s=120)
    assert (row.rounds, row.moves, row.sim_time_s, row.conflicts) == \
        (again.rounds, again.fleet.moves, again.sim_time_s, again.conflicts)
    summary = msgspec.json.decode((tmp_path / "sw" / row.out / "summary.json").read_bytes(),
                                  type=mazebot.FleetRunResult)
    assert msgspec.structs.replace(summary, wall_s=0.0) == \
        msgspec.structs.replace(again, wall_s=0.0)
    assert row.key.endswith("/dstar-x2/lidar/map/orth/physics-memory/0"), row.key
    assert row.reached and row.rounds and row.robot_contacts == 0 and row.collisions == 0, row
    assert row.sim_time_s and row.sim_time_s > 0
    # --record summary (a physics sweep's default): the fleet's summary.json in its folder
    assert (tmp_path / "sw" / row.out / "summary.json").exists()
