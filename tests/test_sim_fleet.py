"""Unit tests of the fleet simulator (N robots in one pybullet DIRECT world, no Zenoh):
independent motion, robot-robot and wall contacts, per-robot LIDAR, bad starts, and a fleet
of one stepping exactly as the lone robot's Simulation."""

from __future__ import annotations

import math
import re
from typing import Literal

import numpy as np
import pytest

from mazebot.common.errors import ConfigError
from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, WALL, Cell, Event, encode
from mazebot.common.walls import cast_rays
from mazebot.sim.config import SimConfig
from mazebot.sim.core import Simulation
from mazebot.sim.fleet import FleetSimulation


def corridor(cells: int) -> Maze:
    """A 1 m wide corridor of ``cells`` cells along +x, walled all round."""
    return Maze.empty(cells, 1, fill=OPEN, boundary=WALL, goals=[(cells - 1, 0)])


def drive(fleet: FleetSimulation, commands: list[tuple[float, float]],
          ticks: int) -> list[Event]:
    """``ticks`` ticks with robot k commanded ``commands[k]`` every tick; the events."""
    events: list[Event] = []
    for _ in range(ticks):
        for k, (v, w) in enumerate(commands):
            fleet.apply_command(k, v, w)
        events += fleet.step_tick()
    return events


def test_each_robot_moves_as_its_own_command_says() -> None:
    room = Maze.empty(3, 2, fill=OPEN, boundary=WALL)
    with FleetSimulation(room, SimConfig(), [(0, 0), (0, 1)]) as f:
        assert f.n == 2 and f.names == ["bot1", "bot2"]
        start = [f.odometry(k) for k in range(2)]
        assert [(o.x_m, o.y_m, o.yaw_rad) for o in start] == [
            pytest.approx((0.5, 0.5, 0.0), abs=1e-6), pytest.approx((0.5, 1.5, 0.0), abs=1e-6)]
        assert drive(f, [(0.2, 0.0), (0.0, 0.0)], 20) == []   # bot1 forward 0.4 m
        moved, still = f.odometry(0), f.odometry(1)
        assert moved.x_m - 0.5 == pytest.approx(0.4, abs=0.02)
        assert moved.v_mps == pytest.approx(0.2, abs=0.01) and abs(moved.y_m - 0.5) < 0.01
        # Standing: only the settling of the spawn (about a millimetre).
        assert math.hypot(still.x_m - 0.5, still.y_m - 1.5) < 5e-3 and abs(still.v_mps) < 2e-3
        drive(f, [(0.0, 0.0), (0.0, math.pi / 2)], 10)         # then bot2 turns, bot1 stands
        drive(f, [(0.0, 0.0), (0.0, 0.0)], 5)
        turned, stood = f.odometry(1), f.odometry(0)
        assert turned.yaw_rad == pytest.approx(math.pi / 2, abs=0.03)
        assert math.hypot(turned.x_m - 0.5, turned.y_m - 1.5) < 0.01
        assert stood.x_m == pytest.approx(moved.x_m, abs=0.01) and abs(stood.yaw_rad) < 0.01
        assert [c.commands for c in f.counters] == [35, 35]
        assert [c.ticks for c in f.counters] == [35, 35]


def test_robots_driven_head_on_touch_once() -> None:
    maze = corridor(4)
    with FleetSimulation(maze, SimConfig(), [(1, 0), (2, 0)]) as f:
        # 0.2 m/s closing over the 0.79 m between them, then both keep pushing.
        events: list[Event] = []
        at_onset: list[float] = []
        for _ in range(60):
            new = drive(f, [(0.1, 0.0), (-0.1, 0.0)], 1)
            if new and not events:
                at_onset = [f.true_pose(k).x_m for k in range(2)]
                # A contact is the event of both robots.
                assert f.events_of == [new, new]
            events += new
        gap = f.true_pose(1).x_m - f.true_pose(0).x_m
    assert [e.kind for e in events] == ["robot_contact"], [e.message for e in events]
    ev = events[0]
    assert ev.source == "sim" and ev.stamp_ns > 0
    assert "bot1" in ev.message and "bot2" in ev.message and str(ev.cell) in ev.message
    assert at_onset[0] < ev.x_m < at_onset[1] and ev.cell == maze.cell_at(ev.x_m, ev.y_m)
    # Still touching at the end (two 0.105 m radii), yet one event: onsets only.
    assert gap == pytest.approx(0.21, abs=0.01)
    assert [c.robot_contacts for c in f.counters] == [1, 1]
    assert [c.collisions for c in f.counters] == [0, 0]


def test_a_robot_driven_into_a_wall_is_a_collision_of_that_robot_only() -> None:
    with FleetSimulation(corridor(4), SimConfig(), [(0, 0), (2, 0)],
                         names=["red", "blue"]) as f:
        # red backwards into the west wall, 0.37 m behind it; blue stands.
        events: list[Event] = []
        for _ in range(40):
            new = drive(f, [(-0.2, 0.0), (0.0, 0.0)], 1)
            assert f.events_of == [new, []], "a wall contact is its robot's event only"
            events += new
        assert f.in_contact(0) and not f.in_contact(1)
    assert 1 <= len(events) <= 2 and {e.kind for e in events} == {"collision"}
    assert all(e.message.startswith("red touched a wall at ") and "blue" not in e.message
               for e in events), [e.message for e in events]
    assert events[0].cell == (0, 0) and events[0].source == "sim"
    assert [c.collisions for c in f.counters] == [len(events), 0]
    assert [c.robot_contacts for c in f.counters] == [0, 0]


def test_each_scan_is_from_its_own_robot_and_sees_walls_only() -> None:
    maze = corridor(4)
    cfg = SimConfig(lidar_noise_sigma_m=0.0)
    with FleetSimulation(maze, cfg, [(0, 0), (1, 0)]) as f:
        scans = [f.scan(k) for k in range(2)]
        for k, scan in enumerate(scans):
            p = f.true_pose(k)
            exact = cast_rays(f.world.boxes, p.x_m, p.y_m,
                              p.yaw_rad + np.asarray(scan.angles_rad()),
                              range_min_m=scan.range_min_m, range_max_m=scan.range_max_m)
            expected = np.where(np.isfinite(exact), exact, scan.range_max_m + 1.0)
            assert np.allclose(scan.ranges_m, expected, atol=1e-6), k
            assert set(f.lidars[k].last_hit_ids) <= {f.ray_walls_id, -1}
        assert [c.scans for c in f.counters] == [1, 1]
    half = cfg.wall_thickness_m / 2
    # East: bot1's ray passes through bot2 (0.9 m ahead) to the east wall.
    assert scans[0].ranges_m[0] == pytest.approx(4.0 - 0.5 - half, abs=1e-4)
    assert scans[1].ranges_m[0] == pytest.approx(4.0 - 1.5 - half, abs=1e-4)
    # West: bot2's ray passes through bot1 to the west wall.
    assert scans[1].ranges_m[180] == pytest.approx(1.5 - half, abs=1e-4)
    assert scans[0].ranges_m != scans[1].ranges_m


@pytest.mark.parametrize("starts, cell", [
    ([], "no start cells"),
    ([(0, 0), (4, 0)], "(4, 0)"),
    ([(-1, 0)], "(-1, 0)"),
    ([(0, 0), (1, 0), (0, 0)], "(0, 0)"),
    ([(0.5, 0)], "(0.5, 0)"),
])
def test_bad_starts_are_refused_naming_the_cell(starts: list[Cell], cell: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(cell)) as err:
        FleetSimulation(corridor(4), SimConfig(), starts)
    assert "\n" not in str(err.value)


def test_names_must_match_the_robots() -> None:
    with pytest.raises(ConfigError, match="1 names for 2 robots"):
        FleetSimulation(corridor(4), SimConfig(), [(0, 0), (1, 0)], names=["a"])
    with pytest.raises(ConfigError, match="'a' is given twice"):
        FleetSimulation(corridor(4), SimConfig(), [(0, 0), (1, 0)], names=["a", "a"])


@pytest.mark.parametrize("odom", ["truth", "wheel"])
def test_a_fleet_of_one_steps_as_the_lone_robot(odom: Literal["truth", "wheel"]) -> None:
    maze = Maze.empty(3, 3, fill=OPEN, boundary=WALL, start=(1, 1))
    cfg = SimConfig(odom=odom, seed=5)

    def commands(k: int) -> tuple[float, float] | None:
        # A pause from tick 30 lets the watchdog stop the robot.
        return None if 30 <= k < 40 else (0.05 + 0.003 * k, 1.2 * math.sin(k / 6))

    lone, fleet = [], []
    with Simulation(maze, cfg) as s, FleetSimulation(maze, cfg, [maze.start]) as f:
        for k in range(50):
            c = commands(k)
            if c is not None:
                s.apply_command(*c)
                f.apply_command(0, *c)
            s.step_tick()
            f.step_tick()
            lone += [encode(s.odometry()), encode(s.scan())]
            fleet += [encode(f.odometry(0)), encode(f.scan(0))]
        assert s.counters == f.counters[0] and s.counters.watchdog_stops == 1
    assert lone == fleet
