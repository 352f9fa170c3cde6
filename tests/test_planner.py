"""Planner cores: the seed reproduction, the diagonal rule, property tests over random maps
and generated mazes, D* Lite's repairs against A*, no path."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mazebot.common.errors import ConfigError
from mazebot.common.grid import DIRECTIONS, SQRT2, Grid, direction_of, path_cost
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.services.planner.base import changed_edges, path_problems
from mazebot.services.planner.dstar import DStarLitePlanner
from mazebot.services.planner.explore import explore, sense
from mazebot.services.planner.registry import PLANNERS, make_planner

SEED_FIRST_PLAN = [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (4, 1), (4, 2), (4, 3), (4, 4)]
# The seed's second tentative plan, start first (docs/seed.md#figures-reproduced).
SEED_SECOND_PLAN = [(2, 1), (3, 1), (4, 1), (4, 2), (4, 3), (4, 4)]
SEED_TRAVERSAL = [(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (4, 1), (3, 1), (2, 1),
                  (2, 2), (2, 3), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4), (1, 4), (2, 4), (2, 5),
                  (2, 6), (2, 7), (3, 7), (4, 7), (4, 6), (4, 7), (3, 7), (3, 6), (3, 5), (4, 5),
                  (4, 4)]
SEED_SHORTEST = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 2), (1, 3), (0, 3), (0, 4), (1, 4),
                 (2, 4), (2, 5), (2, 6), (2, 7), (3, 7), (3, 6), (3, 5), (4, 5), (4, 4)]


# ----- the seed, move for move (docs/seed.md#figures-reproduced) ----------------------------
def test_seed_planner_reproduces_the_report() -> None:
    r = explore(load_maze(), make_planner("seed"), sensing="cell")
    assert r.first_plan == SEED_FIRST_PLAN
    assert r.traversed == SEED_TRAVERSAL
    assert r.moves == 30
    assert r.shortest == SEED_SHORTEST
    assert r.shortest_moves == 18
    assert r.reached and r.status == "reached"
    # The seed's second tentative plan is the one made on first reaching (2, 1).
    assert r.plans[r.traversed.index((2, 1))] == SEED_SECOND_PLAN


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_lidar_sensing_reaches_the_seed_goal_in_at_most_20_moves(name: str) -> None:
    r = explore(load_maze(), make_planner(name), sensing="lidar")
    assert r.reached and r.moves <= 20, r.traversed
    assert r.optimal_moves == 18


@pytest.mark.slow
def test_lidar_beats_seed_cell_sensing_on_generated_braided_mazes() -> None:
    # The headline comparison: 50 braided 16x16 mazes (`mazebot bench planner --explore 50` too).
    mazes = [generate(16, 16, seed=s, braid=0.5) for s in range(50)]
    runs = {("seed", "cell"): [explore(m, make_planner("seed"), sensing="cell") for m in mazes]}
    runs |= {(n, "lidar"): [explore(m, make_planner(n), sensing="lidar") for m in mazes]
             for n in sorted(PLANNERS)}
    for (n, sensing), rs in runs.items():
        assert all(r.reached for r in rs), f"{n}/{sensing} did not reach every goal"
    mean = {k: float(np.mean([r.moves for r in rs])) for k, rs in runs.items()}
    best = min((k for k in mean if k[1] == "lidar"), key=mean.__getitem__)
    print(f"mean moves over {len(mazes)} braided 16x16 mazes: "
          + ", ".join(f"{n}/{s} {v:.2f}" for (n, s), v in mean.items())
          + f"; best with lidar: {best[0]} {mean[best]:.2f}")
    assert mean[best] < mean["seed", "cell"], mean


# ----- the graph and the diagonal rule -------------------------------------------------------
def _open_box(w: int, h: int, fill: int = OPEN) -> Maze:
    return Maze.empty(w, h, fill=fill, boundary=WALL, goals=[(w - 1, h - 1)])


def test_diagonal_needs_every_wall_at_the_corner_known_open() -> None:
    m = _open_box(2, 2)
    g = Grid.from_maze(m, diagonal=True)
    assert ((1, 1), SQRT2) in g.moves((0, 0))
    for cell, d in (((0, 0), "E"), ((0, 0), "N"), ((1, 0), "N"), ((0, 1), "E")):
        for state in (UNKNOWN, WALL):
            m2 = m.copy()
            m2.set_wall(cell, d, state)
            moves = dict(Grid.from_maze(m2, diagonal=True).moves((0, 0)))
            assert (1, 1) not in moves, (cell, d, state)
    # Without the option there are no diagonal moves at all.
    assert all(abs(n[0]) + abs(n[1]) == 1 for n, _ in Grid.from_maze(m).moves((0, 0)))


def test_unknown_walls_are_open_and_out_of_bounds_never() -> None:
    m = Maze.empty(3, 1, fill=UNKNOWN, goals=[(2, 0)])
    assert sorted(n for n, _ in Grid.from_maze(m).moves((0, 0))) == [(1, 0)]
    for name in PLANNERS:
        assert make_planner(name).plan(m, (0, 0), [(2, 0)]) == [(0, 0), (1, 0), (2, 0)]


def test_diagonal_planners_cut_corners_through_known_open_space() -> None:
    m = _open_box(4, 4)
    for name in PLANNERS:
        p = make_planner(name, diagonal=True).plan(m, (0, 0), [(3, 3)])
        assert p is not None and path_cost(p) == pytest.approx(3 * SQRT2), (name, p)


def test_goal_sets_plan_to_the_nearest_goal() -> None:
    m = _open_box(6, 1)
    for name in PLANNERS:
        assert make_planner(name).plan(m, (2, 0), [(0, 0), (5, 0)]) == [(2, 0), (1, 0), (0, 0)]


def test_unknown_planner_name_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown planner 'bfs'; known: seed"):
        make_planner("bfs")


def test_changed_edges_lists_every_difference() -> None:
    a, b = _open_box(3, 3), _open_box(3, 3)
    b.set_wall((1, 1), "E", WALL)
    b.set_wall((0, 0), "N", UNKNOWN)
    assert sorted(changed_edges(a.h, a.v, b.h, b.v)) == [("h", 1, 0), ("v", 1, 2)]


# ----- no path ---------------------------------------------------------------------------------
def walled_goal_maze() -> Maze:
    m = generate(5, 5, seed=3, braid=0.3)
    for d in DIRECTIONS:
        m.set_wall(m.goals[0], d, WALL)
    m.goals = (m.goals[0],)
    return m


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_unsolvable_maze_ends_with_no_path(name: str) -> None:
    r = explore(walled_goal_maze(), make_planner(name), sensing="cell")
    assert r.status == "no_path" and not r.reached
    assert r.optimal_moves is None


# ----- property tests ------------------------------------------------------------------------
def reference_cost(m: Maze, start: Cell, goals: list[Cell], *, diagonal: bool) -> float:
    """Dijkstra written from the move rules (4-moves through non-walls, unknown open;
    diagonals only through four known-open edges), independent of services.planner."""
    def ok4(c: Cell, d: str) -> bool:
        return m.passable(c, d, unknown_open=True)

    def steps(c: Cell) -> list[tuple[Cell, float]]:
        out = [((c[0] + dx, c[1] + dy), 1.0) for d, (dx, dy) in DIRECTIONS.items() if ok4(c, d)]
        if diagonal:
            for ex, ny in (("E", "N"), ("W", "N"), ("W", "S"), ("E", "S")):
                dx, dy = DIRECTIONS[ex][0], DIRECTIONS[ny][1]
                n, side_x, side_y = (c[0] + dx, c[1] + dy), (c[0] + dx, c[1]), (c[0], c[1] + dy)
                if m.in_bounds(n) and m.wall(c, ex) == OPEN and m.wall(c, ny) == OPEN and \
                        m.wall(side_x, ny) == OPEN and m.wall(side_y, ex) == OPEN:
                    out.append((n, math.sqrt(2)))
        return out

    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, c = heapq.heappop(heap)
        if c in goals:
            return d
        if d > dist[c]:
            continue
        for n, w in steps(c):
            if d + w < dist.get(n, math.inf) - 1e-12:
                dist[n] = d + w
                heapq.heappush(heap, (d + w, n))
    return math.inf


@st.composite
def known_maps(draw: st.DrawFn) -> tuple[Maze, Cell, list[Cell]]:
    w, h = draw(st.integers(1, 9)), draw(st.integers(1, 9))
    p_wall = draw(st.sampled_from([0.1, 0.3, 0.5]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    states = np.array([UNKNOWN, OPEN, WALL], dtype=np.int8)
    probs = [(1 - p_wall) / 2, (1 - p_wall) / 2, p_wall]
    m = Maze.empty(w, h, fill=UNKNOWN, boundary=WALL)
    m.h[1:h, :] = rng.choice(states, size=(h - 1, w), p=probs)
    m.v[:, 1:w] = rng.choice(states, size=(h, w - 1), p=probs)
    cells = st.tuples(st.integers(0, w - 1), st.integers(0, h - 1))
    start = draw(cells)
    goals = draw(st.lists(cells, min_size=1, max_size=4, unique=True))
    m.goals = tuple(goals)
    return m, start, goals


@settings(max_examples=150, deadline=None)
@given(known_maps(), st.booleans())
def test_every_plan_is_valid_and_the_optimal_planners_are_shortest(
        case: tuple[Maze, Cell, list[Cell]], diagonal: bool) -> None:
    m, start, goals = case
    best = reference_cost(m, start, goals, diagonal=diagonal)
    for name, cls in PLANNERS.items():
        path = make_planner(name, diagonal=diagonal).plan(m, start, goals)
        if math.isinf(best):
            assert path is None, name
            continue
        assert path is not None, name
        assert path_problems(m, path, start, goals, diagonal=diagonal) == [], (name, path)
        # The seed's FIFO BFS is exact for unit costs only; with sqrt(2) moves it is not.
        if cls.optimal and not (name == "seed" and diagonal):
            assert path_cost(path) == pytest.approx(best), (name, path)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 1.0]), st.booleans(),
       st.sampled_from(["cell", "lidar"]))
def test_dstar_repairs_match_astar_after_every_discovery(seed: int, braid: float,
                                                        diagonal: bool, sensing: str) -> None:
    true = generate(10, 8, seed=seed, braid=braid)
    known = true.unknown_copy()
    planners = {n: make_planner(n, diagonal=diagonal) for n in PLANNERS}
    cell = true.start
    sense(true, known, cell, sensing)  # type: ignore[arg-type]
    for _ in range(400):
        if cell in true.goals:
            break
        paths = {n: p.plan(known, cell, true.goals) for n, p in planners.items()}
        for n, path in paths.items():
            assert path is not None, n
            assert path_problems(known, path, cell, true.goals, diagonal=diagonal) == [], n
        assert path_cost(paths["dstar"]) == pytest.approx(path_cost(paths["astar"]))  # type: ignore[arg-type]
        assert path_cost(paths["floodfill"]) == pytest.approx(path_cost(paths["astar"]))  # type: ignore[arg-type]
        cell = paths["dstar"][1]  # type: ignore[index]
        sense(true, known, cell, sensing)  # type: ignore[arg-type]
    assert cell in true.goals, f"seed {seed}: did not reach the goal"


def test_dstar_repairs_its_search_instead_of_starting_again() -> None:
    # 64x64 braided mazes, fully known; the robot at the start has planned once, then finds a
    # wall on its path: the first edge of the path whose closing makes the way longer (but
    # leaves one). The repair must expand far fewer cells than a fresh D* Lite on the new map
    # (summed over the mazes: under 1/5; each maze: under 1/2) and give a path as short.
    # Measured: 0.12 summed, 0.02-0.25 per maze; a search from scratch would be ~1.
    rows = []
    for seed in range(8):
        true = generate(64, 64, seed=seed, braid=0.5)
        start, goals = true.start, true.goals
        dstar = DStarLitePlanner()
        path = dstar.plan(true, start, goals)
        assert path is not None
        before = path_cost(path)
        astar = make_planner("astar")
        for a, b in zip(path, path[1:], strict=False):
            walled = true.copy()
            walled.set_wall(a, direction_of(a, b), WALL)
            detour = astar.plan(walled, start, goals)
            if detour is not None and path_cost(detour) > before:
                break
        else:
            pytest.fail(f"seed {seed}: no wall on the path lengthens it")
        done = dstar.expansions
        repaired = dstar.plan(walled, start, goals)
        repair = dstar.expansions - done
        fresh = DStarLitePlanner()
        scratch = fresh.plan(walled, start, goals)
        assert repaired is not None and scratch is not None
        assert path_problems(walled, repaired, start, goals) == [], (seed, repaired)
        assert path_cost(repaired) == path_cost(scratch) == path_cost(detour), seed
        assert fresh.expansions > 0
        rows.append((seed, (a, b), repair, fresh.expansions))
    print("D* Lite repair / fresh expansions:",
          ", ".join(f"seed {s} wall {w}: {r}/{f}" for s, w, r, f in rows))
    for s, w, r, f in rows:
        assert r < f / 2, f"seed {s}, wall {w}: the repair expanded {r}, a fresh search {f}"
    repair_total, fresh_total = sum(r[2] for r in rows), sum(r[3] for r in rows)
    assert repair_total < fresh_total / 5, (repair_total, fresh_total)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_replanning_on_16x16_is_under_a_millisecond(name: str) -> None:
    import time

    true = generate(16, 16, seed=5, braid=0.5)
    r = explore(true, make_planner(name), sensing="cell")
    known = true.unknown_copy()
    p = make_planner(name)
    times = []
    for cell in r.traversed[:-1]:
        sense(true, known, cell, "cell")
        t0 = time.perf_counter()
        assert p.plan(known, cell, true.goals) is not None
        times.append(time.perf_counter() - t0)
    median_ms = 1000 * float(np.median(times[1:]))
    print(f"{name}: median replan on 16x16 {median_ms:.3f} ms over {len(times) - 1}")
    assert median_ms < 1.0


def test_floodfill_prefers_going_straight_among_equal_steps() -> None:
    m = _open_box(3, 3)
    east = make_planner("floodfill")
    east.plan(m, (0, 1), [(2, 2)])
    assert east.plan(m, (1, 1), [(2, 2)]) == [(1, 1), (2, 1), (2, 2)]  # came heading +x
    north = make_planner("floodfill")
    north.plan(m, (1, 0), [(2, 2)])
    assert north.plan(m, (1, 1), [(2, 2)]) == [(1, 1), (1, 2), (2, 2)]  # came heading +y
