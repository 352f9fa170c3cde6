"""The compiled range-detection kernels against their NumPy reference: the same counts,
observations and maps, bit for bit, on scans of generated mazes from random poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.services.range_detect import kernel
from mazebot.services.range_detect import lidar as L
from mazebot.services.range_detect.core import RangeDetector
from mazebot.services.range_detect.params import DetectorParams
from mazebot.services.range_detect.synth import ScanSpec, ScanSynth, drive, path_poses

P = DetectorParams()
#: A micromouse-sized cell: thin walls, short margins.
SMALL = DetectorParams(wall_thickness_m=0.012, hit_tol_m=0.01, free_tol_m=0.01,
                       end_margin_m=0.02)


@pytest.fixture
def compiled() -> kernel.Kernels:
    k = kernel.kernels()
    if k is None:
        pytest.fail("the range-detection kernels did not compile (is numba installed, and "
                    f"{kernel.JIT_ENV} not 0?)")
    return k


def _rays(synth: ScanSynth, x: float, y: float, yaw: float, p: DetectorParams) -> L.Rays:
    sp = synth.spec
    ranges = synth.ranges(x, y, yaw)
    angles = yaw + sp.angle_min_rad + sp.angle_increment_rad * np.arange(sp.n_rays)
    return L.Rays.build(x, y, angles, ranges, range_min_m=sp.range_min_m,
                        range_max_m=sp.range_max_m, free_tol_m=p.free_tol_m)


def _kernel_counts(k: kernel.Kernels, rays: L.Rays, maze: Maze, p: DetectorParams,
                   spec: ScanSpec) -> np.ndarray:
    w, h = maze.width, maze.height
    out = np.zeros(2 * ((h + 1) * w + (w + 1) * h), dtype=np.int64)
    args = L.kernel_args(rays.x_m, rays.y_m, rays.angles_rad, rays.ranges_m, spec.range_min_m,
                         spec.range_max_m, w, h, maze.cell_size_m, p)
    k.counts(*args[:13], out)  # observe's arguments but the two of the classification
    return out


@pytest.mark.parametrize(("size", "cell_m", "seed"),
                         [(8, 1.0, 1), (16, 1.0, 2), (16, 0.18, 3), (5, 0.5, 4)])
def test_the_kernel_counts_and_observes_every_edge_as_the_numpy_reference(
        compiled: kernel.Kernels, size: int, cell_m: float, seed: int) -> None:
    maze = generate(size, size, seed=seed, braid=0.3, cell_size_m=cell_m)
    p, spec = (P, ScanSpec()) if cell_m >= 0.5 else (
        SMALL, ScanSpec(range_min_m=0.03, range_max_m=1.2, noise_sigma_m=0.002,
                        wall_thickness_m=SMALL.wall_thickness_m))
    synth = ScanSynth(maze, spec, rng=np.random.default_rng(seed))
    rng = np.random.default_rng(100 + seed)
    seen = 0
    for n in range(60):
        i, j = rng.integers(0, size, 2)
        # Cell centres with right-angle headings (rays exactly along the grid lines) and
        # anywhere in a cell with any heading.
        if n % 3 == 0:
            x, y = maze.cell_center((int(i), int(j)))
            yaw = float(rng.integers(0, 4)) * math.pi / 2
        else:
            x = (i + rng.uniform(0.15, 0.85)) * cell_m
            y = (j + rng.uniform(0.15, 0.85)) * cell_m
            yaw = float(rng.uniform(-math.pi, math.pi))
        rays = _rays(synth, float(x), float(y), yaw, p)
        ref = L._counts(rays, size, size, cell_m, p)
        got = _kernel_counts(compiled, rays, maze, p, spec)
        assert np.array_equal(got, ref), f"counts differ at pose ({x}, {y}, {yaw})"
        args = (rays.x_m, rays.y_m, rays.angles_rad, rays.ranges_m)
        kw = {"range_min_m": spec.range_min_m, "range_max_m": spec.range_max_m,
              "width": size, "height": size, "cell_size_m": cell_m, "p": p}
        for a, b in zip(L.observe_scan(*args, **kw),
                        L.observe_scan(*args, **kw, compiled=False), strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
        seen += int(ref.sum() > 0)
    assert seen >= 55, "the scans reached hardly any edge: the comparison proved little"


def _drive_detector(maze: Maze, jit: str, monkeypatch: pytest.MonkeyPatch
                    ) -> tuple[list[bool], RangeDetector]:
    monkeypatch.setenv(kernel.JIT_ENV, jit)
    kernel.reset()
    det = RangeDetector(maze.width, maze.height, maze.cell_size_m, "lidar",
                        start=maze.start, goals=maze.goals)
    path = maze.shortest_path()
    assert path is not None
    synth = ScanSynth(maze, rng=np.random.default_rng(7))
    changed = [det.update(scan, odom) for scan, odom in drive(synth, path_poses(maze, path))]
    return changed, det


def test_a_detector_builds_the_same_map_with_and_without_the_kernels(
        monkeypatch: pytest.MonkeyPatch) -> None:
    maze = generate(8, 8, seed=5, braid=0.3)
    try:
        fast_changes, fast = _drive_detector(maze, "1", monkeypatch)
        assert kernel.kernels() is not None, "the kernels were not used"
        slow_changes, slow = _drive_detector(maze, "0", monkeypatch)
        assert kernel.kernels() is None, f"{kernel.JIT_ENV}=0 still compiled"
    finally:
        monkeypatch.undo()
        kernel.reset()
    assert fast_changes == slow_changes
    assert sum(fast_changes) > 5, "the drive hardly changed the map"
    assert fast.version == slow.version and fast.integrated == slow.integrated
    for a, b in ((fast.map.h, slow.map.h), (fast.map.v, slow.map.v),
                 (fast._score_h, slow._score_h), (fast._score_v, slow._score_v)):
        assert np.array_equal(a, b)


def test_without_a_folder_to_cache_in_the_kernels_are_compiled_uncached(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import numba

    njit = numba.njit
    asked: list[bool] = []

    def no_cache(*args: object, **kwargs: object) -> object:
        asked.append(bool(kwargs.get("cache")))
        if kwargs.get("cache"):  # as numba says when no cache locator fits the file
            def refuse(f: object) -> object:
                raise RuntimeError("cannot cache function: no locator available")
            return refuse
        return njit(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", no_cache)
    kernel.reset()
    try:
        k = kernel.kernels()
        assert k is not None and asked[0] is True
        # The smallest kernel, compiled uncached: the others compile as it does.
        score, grid = np.array([[1.5, -1.5, 0.0]]), np.full((1, 3), -1, dtype=np.int8)
        assert k.fuse(score, np.array([[1.0, -1.0, 1.0]]), grid, 2.0, 6.0, 1, 0)
        assert grid.tolist() == [[1, 0, -1]] and score.tolist() == [[2.5, -2.5, 1.0]]
    finally:
        monkeypatch.undo()
        kernel.reset()
