"""Range detection, pure core: synthetic scans of known mazes through RangeDetector."""

from __future__ import annotations

import math
from functools import cache
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest

from mazebot.common.config import deploy_path, load_config
from mazebot.common.errors import ConfigError
from mazebot.common.maze import DIRECTION_ORDER, Maze, edge_index
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import OPEN, UNKNOWN, WALL, LaserScan, Odometry
from mazebot.common.walls import cast_rays, wall_boxes
from mazebot.services.range_detect.bench import time_mode, workload
from mazebot.services.range_detect.cell import sense_sides
from mazebot.services.range_detect.core import RangeDetector, RejectedInput
from mazebot.services.range_detect.lidar import Rays
from mazebot.services.range_detect.params import DetectorParams
from mazebot.services.range_detect.synth import Pose, ScanSpec, ScanSynth, drive, path_poses

GENERATED = [(6 + k % 5, 5 + k % 4, 100 + k, (0.0, 0.3, 0.6)[k % 3]) for k in range(20)]
MAZE_IDS = ["seed"] + [f"gen{w}x{h}-s{s}-b{b:g}" for w, h, s, b in GENERATED]


def spin_poses(x_m: float, y_m: float, yaw_rad: float, *, turns: float = 1.0,
               step_rad: float = 0.3) -> list[Pose]:
    """Poses turning in place at (x, y) by ``turns`` full turns."""
    n = max(1, math.ceil(abs(turns) * 2 * math.pi / step_rad))
    return [(x_m, y_m, yaw_rad + turns * 2 * math.pi * k / n) for k in range(1, n + 1)]


@cache
def maze_by_id(name: str) -> Maze:
    if name == "seed":
        return load_maze()
    w, h, s, b = GENERATED[MAZE_IDS.index(name) - 1]
    return generate(w, h, seed=s, braid=b)


@cache
def scans_for(name: str) -> tuple[tuple[LaserScan, Odometry], ...]:
    """Noisy scans (sigma 0.01 m) along the maze's shortest path; the seed is printed by
    the tests that use it (it is the maze index)."""
    maze = maze_by_id(name)
    path = maze.shortest_path(unknown_open=False)
    assert path, f"{name}: no path start->goal"
    synth = ScanSynth(maze, ScanSpec(noise_sigma_m=0.01),
                      rng=np.random.default_rng(MAZE_IDS.index(name)))
    return tuple(drive(synth, path_poses(maze, path)))


def run(maze: Maze, pairs: tuple[tuple[LaserScan, Odometry], ...] | list, mode: str,
        **params: float) -> RangeDetector:
    det = RangeDetector(maze.width, maze.height, maze.cell_size_m, mode,
                        params=DetectorParams(**params))
    for scan, odom in pairs:
        det.update(scan, odom)
    return det


def wrong_edges(det: RangeDetector, truth: Maze) -> list[tuple[str, int, int, int, int]]:
    """Known edges whose state differs from the truth: (grid, j, i, map, truth)."""
    out = []
    for name, got, want in (("h", det.map.h, truth.h), ("v", det.map.v, truth.v)):
        for j, i in zip(*np.nonzero((got != UNKNOWN) & (got != want)), strict=True):
            out.append((name, int(j), int(i), int(got[j, i]), int(want[j, i])))
    return out


def known_set(det: RangeDetector) -> set[tuple[str, int, int]]:
    return ({("h", int(j), int(i)) for j, i in zip(*np.nonzero(det.map.h != UNKNOWN),
                                                    strict=True)}
            | {("v", int(j), int(i)) for j, i in zip(*np.nonzero(det.map.v != UNKNOWN),
                                                      strict=True)})


# ----- the must-shows -----------------------------------------------------------------------
@pytest.mark.parametrize("name", MAZE_IDS)
def test_no_false_or_missed_walls_and_cell_marks_exactly_visited_cells(name: str) -> None:
    maze = maze_by_id(name)
    pairs = scans_for(name)
    print(f"maze {name}, noise seed {MAZE_IDS.index(name)}, {len(pairs)} scans")
    cell = run(maze, pairs, "cell")
    lidar = run(maze, pairs, "lidar")
    assert wrong_edges(cell, maze) == [], f"{name}: cell mode got edges wrong"
    assert wrong_edges(lidar, maze) == [], f"{name}: lidar mode got edges wrong"
    visited = maze.shortest_path(unknown_open=False) or []
    expected = {edge_index(c, d) for c in visited for d in DIRECTION_ORDER}
    assert known_set(cell) == expected, f"{name}: cell mode must know exactly the visited walls"
    assert lidar.known() > cell.known(), (
        f"{name}: lidar knows {lidar.known()} edges, cell {cell.known()}")
    assert known_set(cell) <= known_set(lidar)


@pytest.mark.parametrize("mode", ["cell", "lidar"])
def test_rotating_in_place_does_not_change_the_map(mode: str) -> None:
    maze = maze_by_id("seed")
    pairs = scans_for("seed")
    half = len(pairs) // 2
    synth = ScanSynth(maze, rng=np.random.default_rng(7))
    for stop_at in (1, half):  # at the start (first scan) and mid-run, between two centres
        det = run(maze, pairs[:stop_at], mode)
        before = (det.map.h.copy(), det.map.v.copy(), det.version)
        odom = pairs[stop_at - 1][1]
        spin = spin_poses(odom.x_m, odom.y_m, odom.yaw_rad, turns=2.0)
        for scan, o in drive(synth, spin, first_tick=stop_at):
            assert det.update(scan, o) is False
        assert np.array_equal(det.map.h, before[0]) and np.array_equal(det.map.v, before[1])
        assert det.version == before[2]


@pytest.mark.slow
def test_rotating_at_every_cell_centre_gives_the_same_map() -> None:
    """Turning in place at each centre of the path changes nothing compared with not turning
    (turning poses come from path_poses itself; here every centre gets an extra full turn)."""
    maze = maze_by_id("seed")
    path = maze.shortest_path(unknown_open=False)
    assert path
    plain = path_poses(maze, path)
    spun = []
    for x, y, yaw in plain:
        spun.append((x, y, yaw))
        cx, cy = maze.cell_center(maze.cell_at(x, y))
        if math.hypot(x - cx, y - cy) < 1e-9:
            spun.extend(spin_poses(x, y, yaw, turns=1.0, step_rad=0.8))
    for mode in ("cell", "lidar"):
        a = run(maze, list(drive(ScanSynth(maze, rng=np.random.default_rng(3)), plain)), mode)
        b = run(maze, list(drive(ScanSynth(maze, rng=np.random.default_rng(3)), spun)), mode)
        assert known_set(a) == known_set(b), mode
        assert wrong_edges(b, maze) == []


def test_decided_edges_do_not_flip_on_one_bad_scan() -> None:
    maze = maze_by_id("seed")
    pairs = scans_for("seed")
    for mode in ("cell", "lidar"):
        det = run(maze, pairs, mode)
        before_h, before_v = det.map.h.copy(), det.map.v.copy()
        last = pairs[-1][1]
        # A scan with no returns at all (everything open), from a pose that moved 3 cm: the
        # lidar travel gate lets it in, and it is a new visit of the goal centre for cell mode.
        blind = msgspec.structs.replace(pairs[-1][0], ranges_m=[4.5] * 360)
        away = Odometry(stamp_ns=last.stamp_ns + 1, x_m=last.x_m + 0.3, y_m=last.y_m,
                        yaw_rad=last.yaw_rad)
        det.update(pairs[-1][0], away)  # leave the centre
        back = Odometry(stamp_ns=last.stamp_ns + 2, x_m=last.x_m + 0.03, y_m=last.y_m,
                        yaw_rad=last.yaw_rad)
        used = det.integrated
        det.update(blind, back)
        assert det.integrated == used + 1, f"{mode}: the bad scan was not even integrated"
        decided = (before_h != UNKNOWN), (before_v != UNKNOWN)
        assert np.array_equal(det.map.h[decided[0]], before_h[decided[0]]), mode
        assert np.array_equal(det.map.v[decided[1]], before_v[decided[1]]), mode


def test_lidar_fuses_evidence_and_decides_only_when_clear() -> None:
    """One scan from the start cell's centre decides its own four walls (the cell rule) but
    no distant edge; the distant ones need a second viewpoint."""
    maze = maze_by_id("seed")
    synth = ScanSynth(maze, rng=np.random.default_rng(11))
    det = RangeDetector(maze.width, maze.height, maze.cell_size_m, "lidar")
    x, y = maze.cell_center((0, 0))
    det.update(synth.scan(x, y, 0.0), Odometry(stamp_ns=0, x_m=x, y_m=y, yaw_rad=0.0))
    assert known_set(det) == {edge_index((0, 0), d) for d in DIRECTION_ORDER}
    det.update(synth.scan(x + 0.05, y, 0.0, stamp_ns=1),
               Odometry(stamp_ns=1, x_m=x + 0.05, y_m=y, yaw_rad=0.0))
    assert det.known() > 4
    assert wrong_edges(det, maze) == []


# ----- bad input --------------------------------------------------------------------------
def _scan(**changes: object) -> LaserScan:
    base = dict(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=2 * math.pi / 360,
                range_min_m=0.12, range_max_m=3.5, ranges_m=[1.0] * 360)
    base.update(changes)
    return SimpleNamespace(**base)  # type: ignore[return-value]  # bypasses message checks


@pytest.mark.parametrize(("scan", "odom", "reason"), [
    (_scan(ranges_m=[1.0] * 359), Odometry(stamp_ns=0, x_m=0.5, y_m=0.5, yaw_rad=0.0),
     "scan_length"),
    (_scan(ranges_m=[-0.5] + [1.0] * 359), Odometry(stamp_ns=0, x_m=0.5, y_m=0.5, yaw_rad=0.0),
     "negative_range"),
    (_scan(ranges_m=[float("nan")] * 360), Odometry(stamp_ns=0, x_m=0.5, y_m=0.5, yaw_rad=0.0),
     "scan_nan"),
    (_scan(), Odometry(stamp_ns=0, x_m=-0.2, y_m=0.5, yaw_rad=0.0), "pose_outside"),
    (_scan(), Odometry(stamp_ns=0, x_m=0.5, y_m=8.01, yaw_rad=0.0), "pose_outside"),
])
def test_bad_input_is_rejected_and_the_map_unchanged(scan: LaserScan, odom: Odometry,
                                                     reason: str) -> None:
    maze = maze_by_id("seed")
    det = run(maze, scans_for("seed")[:40], "lidar")
    before = (det.map.h.copy(), det.map.v.copy(), det.version)
    with pytest.raises(RejectedInput) as e:
        det.update(scan, odom)
    assert e.value.reason == reason
    assert np.array_equal(det.map.h, before[0]) and np.array_equal(det.map.v, before[1])
    assert det.version == before[2]


def test_nan_and_negative_ranges_are_rejected_at_decode() -> None:
    good = msgspec.json.encode(_scan().__dict__)
    for bad in (good.replace(b"[1.0,", b"[-1.0,", 1), good.replace(b"[1.0,", b"[NaN,", 1)):
        with pytest.raises((msgspec.ValidationError, msgspec.DecodeError)):
            msgspec.json.decode(bad, type=LaserScan)


# ----- pieces -----------------------------------------------------------------------------
def test_synth_geometry_matches_walls_centred_on_edges() -> None:
    maze = Maze.empty(3, 3, fill=OPEN, boundary=WALL)
    maze.set_wall((0, 0), "E", WALL)  # cell (0, 0): walls E, W, S; open N
    boxes = wall_boxes(maze, thickness_m=0.05)
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])
    r = cast_rays(boxes, 0.5, 0.5, angles, range_max_m=3.5)
    assert r[0] == pytest.approx(0.475) and r[2] == pytest.approx(0.475)
    assert r[3] == pytest.approx(0.475) and r[1] > 1.0
    far = cast_rays(boxes, 0.5, 0.5, angles, range_max_m=0.3)
    assert np.all(np.isinf(far))
    scan = ScanSynth(maze, ScanSpec(noise_sigma_m=0.0, range_max_m=0.3)).scan(0.5, 0.5, 0.0)
    assert scan.ranges_m == [pytest.approx(1.3)] * 360  # no return: range_max + 1
    assert len(scan.ranges_m) == 360 and scan.angle_increment_rad == pytest.approx(
        math.radians(1))


def test_cell_rule_reads_the_four_sides() -> None:
    maze = maze_by_id("seed")
    synth = ScanSynth(maze, rng=np.random.default_rng(5))
    p = DetectorParams()
    for cell in [(0, 0), (4, 4), (2, 3)]:
        cx, cy = maze.cell_center(cell)
        for dx, dy, yaw in ((0.0, 0.0, 0.0), (0.1, -0.1, 1.0), (-0.1, 0.05, -2.5)):
            x, y = cx + dx, cy + dy
            scan = synth.scan(x, y, yaw)
            n = len(scan.ranges_m)
            rays = Rays.build(x, y, yaw + scan.angle_increment_rad * np.arange(n),
                              np.asarray(scan.ranges_m), range_min_m=0.12, range_max_m=3.5,
                              free_tol_m=p.free_tol_m)
            sides = sense_sides(rays, cell, 1.0, p)
            want = {d: 1 if maze.wall(cell, d) == WALL else -1 for d in DIRECTION_ORDER}
            assert sides == want, (cell, dx, dy, yaw)


def test_thinner_walls_without_posts_are_still_read_right() -> None:
    """Robustness to the simulator's exact wall shape: no corner extension, 3 cm thick,
    noise 0.02 m, on a larger braided maze."""
    maze = generate(10, 10, seed=42, braid=0.5)
    path = maze.shortest_path(unknown_open=False)
    assert path
    spec = ScanSpec(noise_sigma_m=0.02, wall_thickness_m=0.03, extend_ends=False)
    pairs = list(drive(ScanSynth(maze, spec, rng=np.random.default_rng(42)),
                       path_poses(maze, path)))
    for mode in ("cell", "lidar"):
        assert wrong_edges(run(maze, pairs, mode), maze) == [], mode


def test_wallmap_carries_version_and_mode() -> None:
    maze = maze_by_id("seed")
    det = run(maze, scans_for("seed")[:30], "lidar")
    msg = det.wallmap(123)
    assert (msg.stamp_ns, msg.version, msg.sensing) == (123, det.version, "lidar")
    assert det.version > 0
    other = RangeDetector(maze.width, maze.height, 1.0, "lidar")
    other.restore(msg)
    assert known_set(other) == known_set(det) and other.version == det.version


def test_unknown_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="sensing mode"):
        RangeDetector(4, 4, 1.0, "sonar")


def test_deploy_config_decodes_and_is_strict(tmp_path) -> None:
    from mazebot.services.range_detect.node import RangeConfig

    cfg = load_config(deploy_path("range_detect.toml"), RangeConfig)
    assert cfg.detector == DetectorParams() and cfg.sensing == "cell" and cfg.lockstep
    bad = tmp_path / "rd.toml"
    bad.write_text('sensing = "lidar"\n[detector]\nwall_thicknes_m = 0.05\n')
    with pytest.raises(ConfigError, match="wall_thicknes_m"):
        load_config(bad, RangeConfig)


def test_lidar_meets_the_5ms_floor_on_16x16() -> None:
    maze = generate(16, 16, seed=1, braid=0.5)
    pairs = workload(maze, seed=1)[:150]
    r = time_mode(maze, pairs, "lidar", params=DetectorParams(min_travel_m=0.0))
    print(f"lidar on 16x16: {r['mean_ms']:.3f} ms/scan mean, {r['p95_ms']:.3f} p95")
    assert r["integrated"] == len(pairs) and r["wrong"] == 0
    assert r["mean_ms"] < 5.0


# ----- against the simulator's own LIDAR (pybullet) ------------------------------------------
@pytest.mark.parametrize("name", ["seed", MAZE_IDS[5], MAZE_IDS[12]])
def test_simulator_lidar_scans_are_read_without_errors(name: str) -> None:
    """The synthetic caster agrees with the simulator's pybullet LIDAR on the same walls, and
    the detector reads the simulator's scans with no false and no missed walls."""
    pb = pytest.importorskip("pybullet")
    from mazebot.sim.lidar import Lidar
    from mazebot.sim.world import build_world

    maze = maze_by_id(name)
    client = pb.connect(pb.DIRECT)
    try:
        build_world(client, maze, thickness_m=0.05, height_m=0.2, wall_group=1)
        lidar = Lidar(client, seed=MAZE_IDS.index(name), hit_mask=1)
        exact = ScanSynth(maze, ScanSpec(noise_sigma_m=0.0))
        path = maze.shortest_path(unknown_open=False)
        assert path
        poses = path_poses(maze, path)
        differ = total = 0
        for x, y, yaw in poses[::3]:
            sim_r = np.where(np.isfinite(s := lidar.true_ranges(x, y, yaw)), s, 4.5)
            ours = exact.ranges(x, y, yaw)
            # pybullet works in float32 (~1 mm); rays grazing a box corner within a fraction
            # of a millimetre may hit in one caster and miss in the other.
            differ += int(np.count_nonzero(np.abs(sim_r - ours) > 5e-3))
            total += len(ours)
        assert differ <= total // 1000, f"{differ} of {total} rays differ by more than 5 mm"
        pairs = [(lidar.scan(k, x, y, yaw), Odometry(stamp_ns=k, x_m=x, y_m=y, yaw_rad=yaw))
                 for k, (x, y, yaw) in enumerate(poses)]
    finally:
        pb.disconnect(physicsClientId=client)
    cell, lidar_det = run(maze, pairs, "cell"), run(maze, pairs, "lidar")
    assert wrong_edges(cell, maze) == [] and wrong_edges(lidar_det, maze) == []
    assert lidar_det.known() > cell.known()


def test_pass_counts_equal_a_ray_by_ray_count_over_every_grid_line() -> None:
    """The vectorised pass counts (which leave out the lines no free part can reach and the
    rays parallel to the lines) equal a plain count, ray by ray and line by line, on random
    rays, axis-parallel ones included."""
    from mazebot.services.range_detect.lidar import _passes

    rng = np.random.default_rng(7)
    along_n, line_n, lo, hi, start = 7, 6, 0.1, 0.9, 0.12
    for _ in range(40):
        a0, c0 = rng.uniform(0, along_n), rng.uniform(0, line_n - 1)
        ang = np.concatenate([rng.uniform(-math.pi, math.pi, 60),
                              [0.0, math.pi / 2, math.pi, -math.pi / 2]])
        da, dc = np.cos(ang), np.sin(ang)
        free = rng.uniform(0, 4.5, ang.size)
        want = np.zeros((line_n, along_n), dtype=int)
        for r in range(ang.size):
            if abs(dc[r]) <= 1e-9:
                continue
            for k in range(line_n):
                d = (k - c0) / dc[r]
                a = a0 + d * da[r]
                i = math.floor(a)
                if start < d < free[r] and 0 <= i < along_n and lo <= a - i <= hi:
                    want[k, i] += 1
        got = _passes(a0, c0, da, dc, start, free, along_n=along_n, line_n=line_n,
                      lo=lo, hi=hi)
        assert np.array_equal(got, want), (a0, c0)
