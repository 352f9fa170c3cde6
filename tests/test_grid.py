"""The grid module: directions and edges, the move graph, and its searches checked against
references written here from the array layout (not from common.grid); no import cycle
between the maze model and the file formats."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mazebot.common import grid
from mazebot.common.grid import (
    DIRECTION_ORDER,
    DIRECTIONS,
    OPPOSITE,
    Grid,
    astar,
    bfs_distances,
    dijkstra_distances,
    direction_of,
    edge_index,
    fifo_search,
    neighbours,
    reachable,
    shortest_path,
    step,
)
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell

INF = math.inf


# ----- references, from the documented layout: h[j, i] south of (i, j), v[j, i] west of (i, j)
def ref_steps(m: Maze, c: Cell, *, unknown_open: bool) -> list[Cell]:
    """4-neighbours reachable from ``c`` in the order +x, +y, -x, -y."""
    x, y = c

    def ok(state: int) -> bool:
        return state == OPEN or (unknown_open and state == UNKNOWN)

    out = []
    if x + 1 < m.width and ok(m.v[y, x + 1]):
        out.append((x + 1, y))
    if y + 1 < m.height and ok(m.h[y + 1, x]):
        out.append((x, y + 1))
    if x > 0 and ok(m.v[y, x]):
        out.append((x - 1, y))
    if y > 0 and ok(m.h[y, x]):
        out.append((x, y - 1))
    return out


def ref_distances(m: Maze, sources: list[Cell], *, unknown_open: bool) -> dict[Cell, float]:
    """Moves from the nearest source, by relaxing every cell until nothing changes."""
    dist = {c: INF for c in m.cells()}
    for s in sources:
        dist[s] = 0.0
    changed = True
    while changed:
        changed = False
        for c in m.cells():
            for n in ref_steps(m, c, unknown_open=unknown_open):
                if dist[c] + 1 < dist[n]:
                    dist[n] = dist[c] + 1
                    changed = True
    return dist


def ref_seed_path(m: Maze, start: Cell, goals: list[Cell], *,
                  unknown_open: bool) -> list[Cell] | None:
    """The path the seed's FIFO search must give: among the shortest paths to the nearest
    goal, the one whose moves, read from the start, come first in the order +x, +y, -x, -y
    (a FIFO queue takes cells in that order level by level). Built by walking down the
    distance-to-goal field, taking the first move in that order that goes one step down."""
    to_goal = ref_distances(m, goals, unknown_open=unknown_open)  # moves are symmetric
    if to_goal[start] == INF:
        return None
    path = [start]
    while to_goal[path[-1]] > 0:
        cur = path[-1]
        path.append(next(n for n in ref_steps(m, cur, unknown_open=unknown_open)
                         if to_goal[n] == to_goal[cur] - 1))
    return path


@st.composite
def tri_state_maps(draw: st.DrawFn) -> tuple[Maze, Cell, list[Cell]]:
    """Random tri-state maps, boundary included (an open boundary must still not lead out)."""
    w, h = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    p_wall = draw(st.sampled_from([0.1, 0.3, 0.5]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    states = np.array([UNKNOWN, OPEN, WALL], dtype=np.int8)
    probs = [(1 - p_wall) / 2, (1 - p_wall) / 2, p_wall]
    m = Maze.empty(w, h)
    m.h = rng.choice(states, size=(h + 1, w), p=probs)
    m.v = rng.choice(states, size=(h, w + 1), p=probs)
    cells = st.tuples(st.integers(0, w - 1), st.integers(0, h - 1))
    start = draw(cells)
    goals = draw(st.lists(cells, min_size=1, max_size=4, unique=True))
    m.goals = tuple(goals)
    return m, start, goals


# ----- directions and edges ----------------------------------------------------------------
def test_directions_are_the_seed_expansion_order() -> None:
    assert DIRECTION_ORDER == ("E", "N", "W", "S")
    assert [DIRECTIONS[d] for d in DIRECTION_ORDER] == [(1, 0), (0, 1), (-1, 0), (0, -1)]
    for d in DIRECTION_ORDER:
        assert step(step((3, 3), d), OPPOSITE[d]) == (3, 3)
        assert direction_of((3, 3), step((3, 3), d)) == d
    for far in ((4, 4), (3, 3), (5, 3)):
        with pytest.raises(ValueError, match="not a move to a 4-neighbour"):
            direction_of((3, 3), far)
    with pytest.raises(ValueError, match="unknown direction 'X'"):
        edge_index((0, 0), "X")


@pytest.mark.parametrize("w,h", [(1, 1), (3, 2), (5, 7)])
def test_each_edge_is_shared_by_the_two_cells_it_separates_and_covers_the_arrays(
        w: int, h: int) -> None:
    m = Maze.empty(w, h)
    seen = set()
    for c in m.cells():
        sides = [edge_index(c, d) for d in DIRECTION_ORDER]
        assert len(set(sides)) == 4, c
        seen.update(sides)
        for d in DIRECTION_ORDER:
            n = step(c, d)
            if m.in_bounds(n):
                assert edge_index(n, OPPOSITE[d]) == edge_index(c, d), (c, d)
    every = {("h", j, i) for j in range(h + 1) for i in range(w)} | \
        {("v", j, i) for j in range(h) for i in range(w + 1)}
    assert seen == every


def test_maze_walls_go_through_the_shared_edge() -> None:
    m = Maze.empty(3, 3, fill=OPEN, boundary=WALL)
    assert m.set_wall((1, 1), "N", WALL) and not m.set_wall((1, 2), "S", WALL)
    assert m.edge(("h", 2, 1)) == WALL == m.wall((1, 2), "S")
    assert m.set_edge(("v", 0, 2), UNKNOWN) and m.wall((1, 0), "E") == UNKNOWN


def test_neighbours_follow_the_predicate_in_the_seed_order() -> None:
    asked: list[str] = []

    def passable(c: Cell, d: str) -> bool:
        asked.append(d)
        return d != "N"

    assert list(neighbours((2, 2), passable)) == [(3, 2), (1, 2), (2, 1)]
    assert asked == ["E", "N", "W", "S"]


# ----- the move graph ----------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(tri_state_maps(), st.booleans())
def test_grid_moves_match_the_array_layout(case: tuple[Maze, Cell, list[Cell]],
                                           unknown_open: bool) -> None:
    m, _, _ = case
    g = Grid.from_maze(m, unknown_open=unknown_open)
    for c in m.cells():
        want = ref_steps(m, c, unknown_open=unknown_open)
        assert [n for n, _ in g.moves(c)] == want, c
        assert all(cost == 1.0 for _, cost in g.moves(c))
        assert list(m.neighbors(c, unknown_open=unknown_open)) == want, c


def test_a_grid_without_unknown_open_keeps_unknown_edges_closed_after_updates() -> None:
    m = Maze.empty(2, 1, fill=UNKNOWN, boundary=WALL)
    closed = Grid.from_maze(m, unknown_open=False)
    assert closed.moves((0, 0)) == [] and Grid.from_maze(m).moves((0, 0)) == [((1, 0), 1.0)]
    closed.set_edge(("v", 0, 1), OPEN)
    assert closed.moves((0, 0)) == [((1, 0), 1.0)]
    closed.set_edge(("v", 0, 1), UNKNOWN)
    assert closed.moves((0, 0)) == []


# ----- searches against the references -------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(tri_state_maps(), st.booleans())
def test_bfs_distances_and_reachability_equal_the_reference(
        case: tuple[Maze, Cell, list[Cell]], unknown_open: bool) -> None:
    m, start, goals = case
    moves = Grid.from_maze(m, unknown_open=unknown_open).moves
    ref = ref_distances(m, goals, unknown_open=unknown_open)
    assert bfs_distances(goals, moves) == {c: d for c, d in ref.items() if d < INF}
    assert dijkstra_distances(goals, moves) == {c: d for c, d in ref.items() if d < INF}
    from_start = ref_distances(m, [start], unknown_open=unknown_open)
    want = {c for c, d in from_start.items() if d < INF}
    assert reachable(start, moves) == want
    assert m.reachable(start, unknown_open=unknown_open) == want


@settings(max_examples=200, deadline=None)
@given(tri_state_maps(), st.booleans())
def test_seed_search_takes_the_first_shortest_path_in_move_order(
        case: tuple[Maze, Cell, list[Cell]], unknown_open: bool) -> None:
    m, start, goals = case
    want = ref_seed_path(m, start, goals, unknown_open=unknown_open)
    moves = Grid.from_maze(m, unknown_open=unknown_open).moves
    assert fifo_search(start, goals, moves) == want
    assert shortest_path(m, start, goals, unknown_open=unknown_open) == want
    assert m.shortest_path(start, goals, unknown_open=unknown_open) == want
    # A* finds a path as short (its tie-break is its own).
    a = astar(start, goals, moves)
    assert (a is None) == (want is None)
    if a is not None and want is not None:
        assert len(a) == len(want) and a[0] == start and a[-1] in goals


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.5, 1.0]))
def test_seed_search_on_generated_mazes_equals_the_reference(seed: int, braid: float) -> None:
    m = generate(9, 7, seed=seed, braid=braid)
    for start in ((0, 0), (8, 6), (8, 0)):
        assert m.shortest_path(start, unknown_open=False) == \
            ref_seed_path(m, start, list(m.goals), unknown_open=False)


def test_shortest_path_ends_and_errors() -> None:
    m = Maze.empty(3, 3, fill=OPEN, boundary=WALL)
    assert shortest_path(m, (1, 1), [(1, 1)]) == [(1, 1)]
    # Ties go +x first: along the bottom row, then up.
    assert shortest_path(m, (0, 0), [(2, 2)]) == [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)]
    for d in DIRECTION_ORDER:
        m.set_wall((1, 1), d, WALL)
    assert shortest_path(m, (0, 0), [(1, 1)]) is None
    assert shortest_path(m, (0, 0), []) is None
    with pytest.raises(ValueError, match=r"cell \(3, 0\) is outside the 3x3 map"):
        shortest_path(m, (0, 0), [(3, 0)])
    # Diagonal moves cut through known-open corners only, at sqrt(2).
    box = Maze.empty(3, 3, fill=OPEN, boundary=WALL)
    assert shortest_path(box, (0, 0), [(2, 2)], diagonal=True) == [(0, 0), (1, 1), (2, 2)]
    box.h[1, 0] = UNKNOWN
    p = shortest_path(box, (0, 0), [(2, 2)], diagonal=True)
    assert p is not None and p[1] != (1, 1) and grid.path_cost(p) == pytest.approx(
        2 + 2 ** 0.5)


# ----- no import cycle --------------------------------------------------------------------------
def test_the_model_does_not_import_the_file_formats_and_grid_neither() -> None:
    code = ("import sys\n"
            "import mazebot.common.grid\n"
            "assert 'mazebot.common.maze' not in sys.modules, 'grid imports maze'\n"
            "import mazebot.common.maze\n"
            "assert 'mazebot.common.mazeio' not in sys.modules, 'maze imports mazeio'\n"
            "import mazebot.common.mazeio\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
