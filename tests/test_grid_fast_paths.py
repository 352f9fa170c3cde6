"""The explorer's fast paths give what the plain code gives: the grid's flat-index searches
and per-cell move cache (also after edge updates), the A* planner's flat search, D* Lite's
reuse of its last walk, the proof's candidates, the maze's wall copy; and the
``mazebot bench explorer_speed`` figures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mazebot.bench.explorer_speed import main as bench_main
from mazebot.common.grid import DIRECTION_ORDER, DIRECTIONS, Grid, astar, bfs_distances
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.services.planner.astar import grid_astar
from mazebot.services.planner.base import changed_edges
from mazebot.services.planner.competition import prove_state
from mazebot.services.planner.dstar import DStarLitePlanner
from mazebot.services.planner.explore import explore
from tests.test_grid import tri_state_maps

Case = tuple[Maze, Cell, list[Cell]]


def ref_bfs(m: Maze, sources: list[Cell], *, unknown_open: bool = True) -> dict[Cell, int]:
    """Distances over the moves of a grid built from scratch, in the order reached."""
    return bfs_distances(sources, Grid.from_maze(m, unknown_open=unknown_open).moves)


@settings(max_examples=150, deadline=None)
@given(tri_state_maps(), st.booleans(), st.booleans(), st.integers(0, 6))
def test_flat_searches_equal_the_breadth_first_search_over_moves(
        case: Case, unknown_open: bool, diagonal: bool, depth: int) -> None:
    m, start, goals = case
    g = Grid.from_maze(m, diagonal=diagonal, unknown_open=unknown_open)
    ref = bfs_distances(goals, g.moves)
    # the same distances, reached in the same order
    assert list(g.distances(goals).items()) == list(ref.items())
    dist, order = g.bfs([g.index(c) for c in goals])
    assert [g.cells[i] for i in order] == list(ref)
    assert all(dist[g.index(c)] == d for c, d in ref.items())
    assert sum(d >= 0 for d in dist) == len(ref)
    assert g.distances(goals, depth=depth) == {c: d for c, d in ref.items() if d <= depth}
    # until: every cell as near as the nearest of them is there, and right
    near = bfs_distances([start], g.moves)
    got = g.distances([start], until=goals)
    hits = [near[c] for c in goals if c in near]
    assert all(near[c] == d for c, d in got.items())
    if hits:
        assert {c for c, d in near.items() if d <= min(hits)} <= set(got)
    else:
        assert got == near


def test_a_source_outside_the_map_is_an_error() -> None:
    with pytest.raises(ValueError, match=r"cell \(3, 0\) is outside the 3x2 map"):
        Grid(3, 2).distances([(3, 0)])


@settings(max_examples=60, deadline=None)
@given(tri_state_maps(), st.booleans(), st.booleans(), st.integers(0, 2**32 - 1))
def test_move_caches_follow_edge_updates(case: Case, unknown_open: bool, diagonal: bool,
                                         seed: int) -> None:
    """After each edge change, the cached moves, the 4-move masks (through the searches and
    the straight reach) and the costs are those of a grid built from the changed map."""
    m, start, _ = case
    rng = np.random.default_rng(seed)
    g = Grid.from_maze(m, diagonal=diagonal, unknown_open=unknown_open)
    for c in m.cells():  # fill the cache first, so that stale entries would show
        g.steps(g.index(c))
    edges = [("h", j, i) for j in range(m.height + 1) for i in range(m.width)] + \
        [("v", j, i) for j in range(m.height) for i in range(m.width + 1)]
    for _ in range(6):
        e = edges[int(rng.integers(len(edges)))]
        state = int(rng.choice([UNKNOWN, OPEN, WALL]))
        m.set_edge(e, state)
        g.set_edge(e, state)
        fresh = Grid.from_maze(m, diagonal=diagonal, unknown_open=unknown_open)
        for c in m.cells():
            i = g.index(c)
            assert g.steps(i) == fresh.steps(i), (e, c)
            assert [(g.cells[k], cost) for k, cost in g.steps(i)] == fresh.moves(c)
            for n, cost in fresh.moves(c):
                assert g.cost(c, n) == cost
            assert g.straight_reach([i], 3) == \
                [i, *(g.index(n) for n in ref_straight_lines(fresh, c, 3))]
        # several sources: each index once, where it first comes
        sources = [int(k) for k in rng.integers(m.width * m.height, size=3)]
        assert g.straight_reach(sources, 2) == list(dict.fromkeys(
            k for s in sources for k in g.straight_reach([s], 2)))
        assert list(g.distances([start]).items()) == \
            list(bfs_distances([start], fresh.moves).items())


def ref_straight_lines(g: Grid, cell: Cell, length: int) -> list[Cell]:
    out = []
    for d in DIRECTION_ORDER:
        dx, dy = DIRECTIONS[d]
        c = cell
        for _ in range(length):
            n = (c[0] + dx, c[1] + dy)
            if not g.in_bounds(n) or not g.passable(c, n):
                break
            out.append(n)
            c = n
    return out


@settings(max_examples=100, deadline=None)
@given(tri_state_maps(), st.booleans())
def test_the_flat_astar_takes_the_same_path_as_astar_over_moves(case: Case,
                                                                 diagonal: bool) -> None:
    m, start, goals = case
    g = Grid.from_maze(m, diagonal=diagonal)
    estimates = [-1.0] * (m.width * m.height)
    want = astar(start, goals, g.moves, diagonal=diagonal)
    assert grid_astar(g, start, goals) == want
    # estimates kept from one search towards the same goals are the same numbers
    assert grid_astar(g, start, goals, estimates=estimates) == want
    for c in m.cells():
        assert grid_astar(g, c, goals, estimates=estimates) == \
            astar(c, goals, g.moves, diagonal=diagonal)


class _FreshWalkDStar(DStarLitePlanner):
    """D* Lite that reads every path down its g values again (no reuse of the last walk)."""

    def _extract(self, start: int) -> list[Cell] | None:
        self._walk = []
        return super()._extract(start)


@pytest.mark.parametrize("seed", [3, 11])
@pytest.mark.parametrize("diagonal", [False, True])
def test_dstar_reusing_its_last_walk_plans_the_same_paths(seed: int, diagonal: bool) -> None:
    maze = generate(10, 10, seed=seed, braid=0.3)
    for task in ("reach", "competition"):
        a = explore(maze, DStarLitePlanner(diagonal=diagonal), sensing="lidar", task=task)
        b = explore(maze, _FreshWalkDStar(diagonal=diagonal), sensing="lidar", task=task)
        assert a == b
        assert len(a.plans) > 10


def ref_candidates(known: Maze, start: Cell, goals: list[Cell]) -> list[tuple[Cell, Cell]]:
    """The proof's candidate edges from their definition, over dicts of cells: for each cell
    the start's search reaches, in that order, its east then its north edge when unknown
    and on a shortest free-space path."""
    ds = ref_bfs(known, [start])
    l_free = min(ds[g] for g in goals if g in ds)
    dg = ref_bfs(known, goals)
    out = []
    for a in ds:
        x, y = a
        for b, state in (((x + 1, y), known.v[y, x + 1]), ((x, y + 1), known.h[y + 1, x])):
            if state == UNKNOWN and b in ds and (ds[a] + 1 + dg[b] == l_free
                                                 or ds[b] + 1 + dg[a] == l_free):
                out.append((a, b))
    return out


@settings(max_examples=150, deadline=None)
@given(tri_state_maps())
def test_the_proof_candidates_follow_their_definition(case: Case) -> None:
    m, start, goals = case
    p = prove_state(m, start, goals)
    free = ref_bfs(m, [start])
    assert p.from_start == free and list(p.from_start) == list(free)
    if p.free_moves < 0 or p.proven:
        assert p.candidates == []
    else:
        assert p.candidates == ref_candidates(m, start, goals)


@settings(max_examples=100, deadline=None)
@given(tri_state_maps(), st.integers(0, 2**32 - 1))
def test_copying_a_cells_walls_is_four_set_walls(case: Case, seed: int) -> None:
    true, cell, _ = case
    rng = np.random.default_rng(seed)
    states = np.array([UNKNOWN, OPEN, WALL], dtype=np.int8)
    known = Maze(true.width, true.height, rng.choice(states, size=true.h.shape),
                 rng.choice(states, size=true.v.shape))
    ref = known.copy()
    want = sum(ref.set_wall(cell, d, true.wall(cell, d)) for d in DIRECTION_ORDER)
    before_h, before_v = known.h.copy(), known.v.copy()
    assert known.copy_walls_from(true, cell) == want
    assert np.array_equal(known.h, ref.h) and np.array_equal(known.v, ref.v)
    edges = changed_edges(before_h, before_v, known.h, known.v)
    ref_edges = [("h", int(j), int(i)) for j, i in np.argwhere(before_h != known.h)] + \
        [("v", int(j), int(i)) for j, i in np.argwhere(before_v != known.v)]
    assert edges == ref_edges and len(edges) == want


def test_the_bench_prints_runs_per_second_and_checks_the_floor(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["--count", "2", "--size", "8", "--repeats", "2", "--floor", "0",
                       "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["planner"] for r in out["rows"]] == ["dstar", "astar"]
    for r in out["rows"]:
        assert r["ms_per_run"] > 0 and r["runs_per_s"] == pytest.approx(
            1000 / r["ms_per_run"], rel=0.01)
    assert out["floor_failures"] == []
    # no process makes a billion runs a second: the floor fails, named on stderr
    assert bench_main(["--count", "1", "--size", "6", "--planners", "seed", "--repeats", "1",
                       "--floor", "1e9"]) == 1
    text = capsys.readouterr()
    assert "seed" in text.out and "runs/s" in text.out
    assert "FLOOR FAILED: seed:" in text.err
    with pytest.raises(SystemExit) as bad:
        bench_main(["--planners", "nope"])
    assert bad.value.code == 2
    assert "--planners: nope not one of" in capsys.readouterr().err
