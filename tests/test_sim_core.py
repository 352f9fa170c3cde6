"""Unit tests of the simulator core (pybullet DIRECT, no Zenoh): world geometry, physics
accuracy, LIDAR against exact geometry, watchdog, clamping, collisions, determinism."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from mazebot.common.config import ConfigError, convert, load_config
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import WALL, LaserScan, decode, encode
from mazebot.common.walls import cast_rays, wall_boxes, wall_runs
from mazebot.sim.config import SimConfig
from mazebot.sim.core import Simulation, clamp_command
from mazebot.sim.robot import ROBOT_RADIUS_M, wheel_speeds
from mazebot.sim.world import wall_mesh

TICK_S = 0.1


@pytest.fixture
def seed_maze() -> Maze:
    return load_maze(None)


@pytest.fixture
def sim(seed_maze: Maze) -> Iterator[Simulation]:
    with Simulation(seed_maze, SimConfig()) as s:
        yield s


def drive(sim: Simulation, v: float, w: float, ticks: int) -> None:
    for _ in range(ticks):
        sim.apply_command(v, w)
        sim.step_tick()


def expected_scan(sim: Simulation, scan: LaserScan) -> np.ndarray:
    """Exact ranges from the true pose to the wall boxes (thickness included); no return is
    range_max + 1 as published."""
    p = sim.true_pose()
    angles = p.yaw_rad + np.asarray(scan.angles_rad())
    exact = cast_rays(sim.world.boxes, p.x_m, p.y_m, angles,
                      range_min_m=scan.range_min_m, range_max_m=scan.range_max_m)
    return np.where(np.isfinite(exact), exact, scan.range_max_m + 1.0)


# ----- configuration ----------------------------------------------------------------------
def test_deploy_config_decodes_strictly() -> None:
    from mazebot.common.config import deploy_path

    cfg = load_config(deploy_path("sim.toml"), SimConfig)
    assert cfg == SimConfig(), "deploy/sim.toml should state the defaults"
    assert cfg.substeps == 12 and cfg.ticks_per_scan == 1 and cfg.tick_ns == 100_000_000


@pytest.mark.parametrize("raw, field", [
    ({"scan_hz": 3.0}, "scan_hz"),
    ({"physics_hz": 245.0}, "substeps"),
    ({"lidar_height_m": 0.3}, "lidar_height_m"),
    ({"odom": "gps"}, "odom"),
    ({"no_such_option": 1}, "no_such_option"),
])
def test_bad_config_is_rejected_with_the_field(raw: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        convert(raw, SimConfig, source="sim.toml")


# ----- world ------------------------------------------------------------------------------
def test_wall_runs_merge_collinear_edges(seed_maze: Maze) -> None:
    runs = wall_runs(seed_maze)
    # Every wall edge is covered by exactly one run.
    edges = int(np.count_nonzero(seed_maze.h == WALL) + np.count_nonzero(seed_maze.v == WALL))
    assert sum(abs(x1 - x0) + abs(y1 - y0) for x0, y0, x1, y1 in runs) == pytest.approx(edges)
    assert len(runs) < edges
    # The south boundary is one run 6 m long.
    assert (0.0, 0.0, 6.0, 0.0) in runs


def test_wall_mesh_is_one_box_per_run(seed_maze: Maze) -> None:
    boxes = wall_boxes(seed_maze, 0.05)
    vertices, indices = wall_mesh(boxes, 0.2)
    assert len(vertices) == 8 * len(boxes) and len(indices) == 36 * len(boxes)
    assert boxes[0][0] == pytest.approx(-0.025)


def test_ray_caster_starts_at_range_min_and_stops_at_range_max() -> None:
    box = [(1.0, -0.5, 1.05, 0.5)]
    east = np.array([0.0])
    assert cast_rays(box, 0.0, 0.0, east, range_max_m=3.5)[0] == pytest.approx(1.0)
    # Entered before range_min and left after it: hit at range_min, as pybullet's rays.
    assert cast_rays(box, 0.0, 0.0, east, range_min_m=1.02, range_max_m=3.5)[0] == 1.02
    assert np.isinf(cast_rays(box, 0.0, 0.0, east, range_min_m=1.1, range_max_m=3.5)[0])
    assert np.isinf(cast_rays(box, 0.0, 0.0, east, range_max_m=0.9)[0])
    assert np.isinf(cast_rays(box, 0.0, 0.0, np.array([math.pi]), range_max_m=3.5)[0])


@pytest.mark.parametrize("extend_ends", [True, False])
def test_merged_runs_cast_like_one_box_per_edge(seed_maze: Maze, extend_ends: bool) -> None:
    """Merging collinear edges into runs changes no range: the union of the boxes is the
    same."""
    h = 0.025
    e = h if extend_ends else 0.0
    per_edge = [(x0 - e, y0 - h, x1 + e, y0 + h) if y0 == y1 else (x0 - h, y0 - e, x0 + h, y1 + e)
                for x0, y0, x1, y1 in seed_maze.wall_segments(WALL)]
    runs = wall_boxes(seed_maze, 2 * h, extend_ends=extend_ends)
    assert len(runs) < len(per_edge)
    rng = np.random.default_rng(0)
    angles = np.arange(360) * math.radians(1)
    for cell in [(i, j) for i in range(seed_maze.width) for j in range(seed_maze.height)]:
        cx, cy = seed_maze.cell_center(cell)
        x, y = cx + rng.uniform(-0.3, 0.3), cy + rng.uniform(-0.3, 0.3)
        yaw = rng.uniform(-math.pi, math.pi)
        a = cast_rays(per_edge, x, y, yaw + angles, range_min_m=0.12, range_max_m=3.5)
        b = cast_rays(runs, x, y, yaw + angles, range_min_m=0.12, range_max_m=3.5)
        assert np.array_equal(a, b), cell


def test_ray_caster_matches_pybullet_on_the_seed_maze(sim: Simulation, seed_maze: Maze) -> None:
    """The shared caster against the simulator's ``rayTestBatch`` from many poses."""
    rng = np.random.default_rng(1)
    angles = np.arange(sim.lidar.rays) * sim.lidar.angle_increment_rad
    differ = total = hits = 0
    for _ in range(3):
        for cell in [(i, j) for i in range(seed_maze.width) for j in range(seed_maze.height)]:
            cx, cy = seed_maze.cell_center(cell)
            x, y = cx + rng.uniform(-0.3, 0.3), cy + rng.uniform(-0.3, 0.3)
            yaw = rng.uniform(-math.pi, math.pi)
            ours = cast_rays(sim.world.boxes, x, y, yaw + angles,
                             range_min_m=sim.lidar.range_min_m,
                             range_max_m=sim.lidar.range_max_m)
            theirs = sim.lidar.true_ranges(x, y, yaw)
            with np.errstate(invalid="ignore"):  # inf - inf
                same = (np.isinf(ours) & np.isinf(theirs)) | (np.abs(ours - theirs) <= 1e-5)
            differ += int(np.count_nonzero(~same))
            total += len(ours)
            hits += int(np.count_nonzero(np.isfinite(ours)))
    # pybullet works in float32; a ray grazing a corner may hit in one caster only.
    assert differ <= total // 1000, f"{differ} of {total} rays differ by more than 0.01 mm"
    assert hits > total // 2 and hits < total


def test_world_is_two_bodies_even_for_a_large_maze() -> None:
    maze = generate(16, 16, seed=3)
    with Simulation(maze, SimConfig(lidar_noise_sigma_m=0.0)) as s:
        import pybullet as pb

        # floor + walls + robot
        assert pb.getNumBodies(physicsClientId=s.client) == 3
        scan = s.scan()
        assert np.allclose(scan.ranges_m, expected_scan(s, scan), atol=1e-6)


# ----- robot ------------------------------------------------------------------------------
def test_spawn_at_start_centre_facing_east(sim: Simulation, seed_maze: Maze) -> None:
    odom = sim.odometry()
    assert (odom.x_m, odom.y_m, odom.yaw_rad) == pytest.approx((0.5, 0.5, 0.0), abs=1e-6)
    assert odom.stamp_ns == 0


def test_wheel_speeds_of_a_body_velocity() -> None:
    wl, wr = wheel_speeds(0.2, 0.0)
    assert wl == wr == pytest.approx(0.2 / 0.033)
    wl, wr = wheel_speeds(0.0, 1.0)
    assert (wl, wr) == pytest.approx((-0.08 / 0.033, 0.08 / 0.033))


def test_straight_line_one_metre(sim: Simulation) -> None:
    drive(sim, 0.2, 0.0, 50)   # 0.2 m/s for 5 s
    drive(sim, 0.0, 0.0, 5)    # settle
    odom = sim.odometry()
    assert odom.x_m - 0.5 == pytest.approx(1.0, abs=0.02)
    assert abs(odom.y_m - 0.5) < 0.01 and abs(odom.yaw_rad) < 0.01


def test_quarter_turn(sim: Simulation) -> None:
    drive(sim, 0.0, math.pi / 2, 10)  # pi/2 rad/s for 1 s
    drive(sim, 0.0, 0.0, 5)
    odom = sim.odometry()
    assert odom.yaw_rad == pytest.approx(math.pi / 2, abs=0.03)
    assert math.hypot(odom.x_m - 0.5, odom.y_m - 0.5) < 0.01


def test_wheel_odometry_tracks_truth_on_a_short_drive(seed_maze: Maze) -> None:
    with Simulation(seed_maze, SimConfig(odom="wheel")) as s:
        drive(s, 0.15, 0.3, 20)
        wheel = s.odometry()
        truth = s.true_pose()
    assert math.hypot(wheel.x_m - truth.x_m, wheel.y_m - truth.y_m) < 0.02
    assert wheel.yaw_rad == pytest.approx(truth.yaw_rad, abs=0.02)
    assert (wheel.x_m, wheel.y_m) != (truth.x_m, truth.y_m)


def test_commands_are_clamped_and_counted(sim: Simulation) -> None:
    assert clamp_command(1.0, -5.0, max_linear_mps=0.22, max_angular_radps=2.84) == (
        0.22, -2.84, True)
    assert clamp_command(math.nan, 0.1, max_linear_mps=0.22, max_angular_radps=2.84) == (
        0.0, 0.1, True)
    assert clamp_command(0.1, 0.1, max_linear_mps=0.22, max_angular_radps=2.84)[2] is False
    assert sim.apply_command(1.0, 0.0) is True
    drive(sim, 1.0, 0.0, 10)
    assert sim.counters.clamped == 11
    assert sim.odometry().v_mps == pytest.approx(0.22, abs=0.005)


def test_watchdog_stops_the_robot_after_half_a_second(sim: Simulation) -> None:
    drive(sim, 0.2, 0.0, 5)
    speeds = []
    for _ in range(10):  # no command from here on
        sim.step_tick()
        speeds.append(sim.odometry().v_mps)
    # Commanded at tick 4 (t = 0.4 s): still driving until t = 0.9 s, stopped after.
    assert speeds[2] == pytest.approx(0.2, abs=0.01)
    assert abs(speeds[-1]) < 0.005
    assert sim.counters.watchdog_stops == 1
    x = sim.odometry().x_m
    sim.step_tick()
    assert sim.odometry().x_m == pytest.approx(x, abs=1e-3)


def test_driving_into_a_wall_is_one_collision_event(sim: Simulation) -> None:
    events = []
    for _ in range(40):  # backwards into the west wall, 0.37 m behind
        sim.apply_command(-0.2, 0.0)
        events += sim.step_tick()
    assert len(events) >= 1 and sim.counters.collisions == len(events)
    ev = events[0]
    assert ev.kind == "collision" and ev.cell == (0, 0)
    # The robot's back is at the wall's face: x = 0.025 + 0.105.
    assert ev.x_m == pytest.approx(0.025 + ROBOT_RADIUS_M, abs=0.02)
    assert sim.in_contact
    # Holding against the wall does not produce an event per tick.
    assert len(events) <= 2


def test_two_runs_are_identical(seed_maze: Maze) -> None:
    def run() -> list[bytes]:
        out = []
        with Simulation(seed_maze, SimConfig(seed=7)) as s:
            for k in range(30):
                s.apply_command(0.1 + 0.003 * k, 0.5 * math.sin(k / 5))
                s.step_tick()
                out += [encode(s.odometry()), encode(s.scan())]
        return out

    assert run() == run()


# ----- LIDAR ------------------------------------------------------------------------------
def test_noise_free_scan_matches_geometry_exactly(seed_maze: Maze) -> None:
    with Simulation(seed_maze, SimConfig(lidar_noise_sigma_m=0.0)) as s:
        drive(s, 0.1, 0.7, 8)
        scan = s.scan()
        assert np.allclose(scan.ranges_m, expected_scan(s, scan), atol=1e-6)
        # Cast among the walls alone: a ray hits them or nothing, never the robot.
        assert set(s.lidar.last_hit_ids) <= {s.ray_walls_id, -1}, set(s.lidar.last_hit_ids)
        assert s.ray_walls_id in s.lidar.last_hit_ids


def test_noisy_scan_within_three_sigma(sim: Simulation) -> None:
    sigma = sim.cfg.lidar_noise_sigma_m
    scan = sim.scan()
    assert len(scan.ranges_m) == 360 and scan.angle_min_rad == 0.0
    exp = expected_scan(sim, scan)
    ranges = np.asarray(scan.ranges_m)
    hit = exp <= scan.range_max_m
    err = ranges[hit] - exp[hit]
    # Gaussian: 99.7 % of rays within 3 sigma, the mean near 0 and the spread near sigma.
    assert np.mean(np.abs(err) <= 3 * sigma) >= 0.99
    assert abs(err.mean()) < 3 * sigma / math.sqrt(hit.sum()) + 1e-3
    assert 0.7 * sigma < err.std() < 1.3 * sigma
    # No return: exactly range_max + 1.
    assert np.all(ranges[~hit] == scan.range_max_m + 1.0)
    assert (~hit).any(), "the seed start cell sees open space beyond 3.5 m somewhere"
    # The published message survives the wire (finite, >= 0).
    assert decode(encode(scan), LaserScan) == scan


def test_known_walls_from_the_start_cell(sim: Simulation) -> None:
    """Cell (0,0) of the seed maze: walls west (x=0) and south (y=0), 0.5 m from the
    centre, measured to the wall face 0.025 m nearer; east wall at x = 2."""
    scan = sim.scan()
    r = scan.ranges_m
    half = sim.cfg.wall_thickness_m / 2
    assert r[180] == pytest.approx(0.5 - half, abs=0.03)   # west
    assert r[270] == pytest.approx(0.5 - half, abs=0.03)   # south
    assert r[0] == pytest.approx(1.5 - half, abs=0.03)     # east


def test_scan_rate_five_hz(seed_maze: Maze) -> None:
    with Simulation(seed_maze, SimConfig(scan_hz=5.0)) as s:
        due = []
        for _ in range(6):
            due.append(s.scan_due())
            s.step_tick()
    assert due == [True, False, True, False, True, False]


def test_noise_is_seeded(seed_maze: Maze) -> None:
    def first_scan(seed: int) -> list[float]:
        with Simulation(seed_maze, SimConfig(seed=seed)) as s:
            return s.scan().ranges_m

    assert first_scan(1) == first_scan(1)
    assert first_scan(1) != first_scan(2)


def test_bench_measures_the_core(seed_maze: Maze) -> None:
    from mazebot.sim.bench import bench_maze, table

    cfg = SimConfig()
    row = bench_maze(seed_maze, cfg, ticks=20, scans=50, chunk=10)
    assert row.collisions == 0, "the bench pattern must not touch a wall"
    assert row.real_time_factor > 0 and row.ms_per_scan > 0 and row.wall_boxes == 25
    assert "seed" in table([row], cfg)
