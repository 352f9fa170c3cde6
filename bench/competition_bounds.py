"""What the choices of a competition run are worth: rollouts on the true maze (an oracle no
mouse has) against the reference mouse, and how much of a 50-maze median is the luck of the
search's tie-breaking.

    mazebot bench competition_bounds [--count 200] [--oracles ties,search,prove]
                                     [--jobs 2] [--size 16] [--braid 0.5]

Every run is the grid explorer's competition run with lidar sensing, scored as ``mazebot
bench planner`` scores it: (search + prove + return moves) / optimal moves, per maze; the
figures are the median and mean over generated braided mazes of seeds 0, 1, ... The
reference is that benchmark's (floodfill, proving on one shortest path: ``line``); every
other row is astar with the default proof (``home``).

- **Tie rules.** In the search, every move onto a shortest free-space path to the goal is as
  good as another to the planner, which takes the first in the order +x, +y, -x, -y. A rule
  picks among those moves by what the robot knows: the order, its heading, the number of
  shortest free-space paths through each, the unknown edges on them, or the mean distance to
  the goal over 64 completions of the unknown walls drawn open with probability 0.9.
- **Scan.** The robot senses, at each cell's centre, every edge the range detector's lidar
  mode decides from one noiseless 360-ray scan there (a 3.5 m LDS-01 sees past corners and
  through side openings, not only 3 cells straight on), instead of the explorer's 3-cell
  line of sight.
- **Oracles.** At each step of one phase (``ties``: only at the search's ties; ``search``,
  ``prove``: every allowed move of that phase), try each move, finish the run from there as
  the default run would on the *true* maze, and keep the move that needs the fewest moves in
  all (the planner's own on equality). This reads the maze the robot is exploring, so it is
  a yardstick, not a strategy.
- **Tie decisions.** Along the default run, each of the search's ties is scored that way,
  move by move: how often each rule picks one of the best, and the moves it costs when not.

Runs are checked as the benchmark checks them: each ends proven, with a speed-run path as
long as the true shortest path; a run that does not raises.
"""

from __future__ import annotations

import argparse
import copy
import math
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing import Pool

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path as csgraph_shortest

from mazebot.common import grid as G
from mazebot.common.grid import Grid
from mazebot.common.maze import Maze
from mazebot.common.mazegen import generate
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.services.planner.competition import (
    Competition,
    Strategy,
    closed_copy,
    prove_state,
)
from mazebot.services.planner.explore import LIDAR_CELLS, sense
from mazebot.services.planner.registry import make_planner
from mazebot.services.range_detect.lidar import Rays, observe
from mazebot.services.range_detect.params import DetectorParams
from mazebot.services.range_detect.synth import ScanSpec, ScanSynth

#: The phases a run's ratio counts; it is over once the speed run starts.
OVER = ("speed_run", "done")
BLOCK = 50  # mazes in ``mazebot bench planner --competition 50``
SAMPLES = 64
SAMPLE_OPEN = 0.9
ORACLES = {"ties": "oracle: the search's ties", "search": "oracle: every search move",
           "prove": "oracle: every prove move"}


@dataclass
class Run:
    """One competition run on the grid explorer's terms, one move at a time; :meth:`fork`
    copies everything but the true maze, so a rollout can finish a copy."""

    true: Maze
    known: Maze
    comp: Competition
    cell: Cell
    moves: int = 0
    prev: Cell | None = None
    #: The hindsight rule's uniform draws per unknown edge, fixed for the run.
    draws: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros(0),) * 2)
    #: What the range detector sees from each cell's centre (None: the explorer's lidar).
    scans: dict[Cell, tuple[np.ndarray, np.ndarray]] | None = None

    @classmethod
    def begin(cls, true: Maze, planner: str = "astar", strategy: Strategy = "home", *,
              scans: dict[Cell, tuple[np.ndarray, np.ndarray]] | None = None) -> Run:
        known = true.unknown_copy()
        # The explorer's targets for the lidar's 3-cell sight; scans see otherwise.
        sight = LIDAR_CELLS if strategy == "home" and scans is None else 0
        comp = Competition(make_planner(planner), start=true.start, goals=tuple(true.goals),
                           strategy=strategy, sight=sight)
        rng = np.random.default_rng(0)
        w, h = true.width, true.height
        draws = (rng.random((SAMPLES, h - 1, w)), rng.random((SAMPLES, h, w - 1)))
        run = cls(true=true, known=known, comp=comp, cell=true.start, draws=draws, scans=scans)
        run.sense()
        return run

    def sense(self) -> None:
        sense_at(self.true, self.known, self.cell, self.scans)

    def fork(self) -> Run:
        true, scans = self.true, self.scans
        self.true, self.scans = None, None  # type: ignore[assignment]
        try:
            out = copy.deepcopy(self)
        finally:
            self.true, self.scans = true, scans
        out.true, out.scans = true, scans
        return out

    def phase(self) -> str:
        self.comp.arrive(self.known, self.cell)
        return self.comp.phase

    def move(self, nxt: Cell) -> None:
        if nxt not in known_moves(self.known, self.cell):
            raise RuntimeError(f"{self.true.name}: move {self.cell} -> {nxt} is not known open")
        self.prev, self.cell = self.cell, nxt
        self.moves += 1
        self.sense()


Chooser = Callable[[Run, Cell], Cell]


def sense_at(true: Maze, known: Maze, cell: Cell,
             scans: dict[Cell, tuple[np.ndarray, np.ndarray]] | None) -> None:
    """Sense from ``cell``'s centre into ``known``: the explorer's lidar, or with ``scans``
    the cell's own walls and what its scan decides."""
    if scans is None:
        sense(true, known, cell, "lidar")
        return
    sense(true, known, cell, "cell")
    for seen, k, t in zip(scans[cell], (known.h, known.v), (true.h, true.v), strict=True):
        k[seen] = t[seen]


def optimal_moves(true: Maze) -> int:
    path = G.shortest_path(true, true.start, tuple(true.goals), unknown_open=False)
    assert path is not None, f"{true.name}: goal unreachable"
    return len(path) - 1


def scan_table(true: Maze) -> dict[Cell, tuple[np.ndarray, np.ndarray]]:
    """Per cell, the edges (h, v masks) one noiseless 360-ray scan from its centre lets the
    range detector's lidar mode decide (services/range_detect/lidar.py), checked against
    the maze: a wrong one raises."""
    params = DetectorParams()
    synth = ScanSynth(true, ScanSpec(noise_sigma_m=0.0))
    angles = synth.spec.angle_min_rad + synth.spec.angle_increment_rad * np.arange(
        synth.spec.n_rays)
    out = {}
    for y in range(true.height):
        for x in range(true.width):
            cx, cy = true.cell_center((x, y))
            rays = Rays.build(cx, cy, angles, synth.ranges(cx, cy, 0.0),
                              range_min_m=synth.spec.range_min_m,
                              range_max_m=synth.spec.range_max_m, free_tol_m=params.free_tol_m)
            obs = observe(rays, true.width, true.height, true.cell_size_m, params)
            for o, t in zip(obs, (true.h, true.v), strict=True):
                if np.any((o == 1) & (t != WALL)) or np.any((o == -1) & (t != OPEN)):
                    raise RuntimeError(f"{true.name}: a scan from {(x, y)} decided a wrong edge")
            out[(x, y)] = (obs[0] != 0, obs[1] != 0)
    return out


def drive(run: Run, choose: Chooser | None = None) -> int:
    """Run to the start of the speed run; ``choose(run, planned)`` may replace the planned
    next cell. Returns the moves of search + prove + return."""
    limit = 16 * run.true.width * run.true.height
    for _ in range(limit):
        if run.phase() in OVER:
            return run.moves
        path = run.comp.plan(run.known, run.cell)  # may turn prove into return
        if path is None or len(path) < 2:
            raise RuntimeError(f"{run.true.name}: no move from {run.cell} in {run.comp.phase}")
        run.move(choose(run, path[1]) if choose else path[1])
    raise RuntimeError(f"{run.true.name}: not over after {limit} moves")


def checked(run: Run, optimal: int, choose: Chooser | None = None) -> float:
    """The run's ratio, after checking it ends as the benchmark requires."""
    total = drive(run, choose)
    if not prove_state(run.known, run.true.start, tuple(run.true.goals)).proven or \
            len(run.comp.speed_path) - 1 != optimal:
        raise RuntimeError(f"{run.true.name}: not proven, or the speed run is not the optimum")
    return total / optimal


def known_moves(known: Maze, cell: Cell) -> list[Cell]:
    return [n for n, _ in Grid.from_maze(closed_copy(known)).moves(cell)]


def tie_options(run: Run) -> list[Cell]:
    """The search's equally good next cells: known-open moves onto a shortest free-space
    path to the goal."""
    free = Grid.from_maze(run.known)
    to_goal = G.bfs_distances(run.comp.goals, free.moves)
    opts = known_moves(run.known, run.cell)
    best = min(to_goal.get(n, math.inf) for n in opts)
    return [n for n in opts if to_goal.get(n, math.inf) == best]


def rollout_totals(run: Run, options: Sequence[Cell]) -> dict[Cell, int]:
    """Moves in all when the next move is each option and the default run follows."""
    out = {}
    for n in options:
        f = run.fork()
        f.move(n)
        out[n] = drive(f)
    return out


def oracle(phase: str, *, ties_only: bool) -> Chooser:
    def choose(run: Run, planned: Cell) -> Cell:
        if run.comp.phase != phase:
            return planned
        opts = tie_options(run) if ties_only else known_moves(run.known, run.cell)
        if len(opts) < 2:
            return planned
        totals = rollout_totals(run, opts)
        return min(opts, key=lambda n: (totals[n], n != planned))
    return choose


# ----- tie rules: what the robot knows, nothing more -----------------------------------------
def _heading(run: Run, n: Cell) -> bool:
    return run.prev is not None and (n[0] - run.cell[0], n[1] - run.cell[1]) == \
        (run.cell[0] - run.prev[0], run.cell[1] - run.prev[1])


def _shortest_paths_through(run: Run, opts: Sequence[Cell]) -> dict[Cell, int]:
    free = Grid.from_maze(run.known)
    to_goal = G.bfs_distances(run.comp.goals, free.moves)
    count: dict[Cell, int] = {}
    for c in sorted(to_goal, key=to_goal.__getitem__):  # nearest the goal first
        d = to_goal[c]
        count[c] = 1 if d == 0 else sum(count[n] for n, _ in free.moves(c)
                                        if to_goal.get(n) == d - 1)
    return {n: count[n] for n in opts}


def _unknown_on_path(run: Run, n: Cell) -> int:
    path = G.shortest_path(run.known, n, run.comp.goals) or []
    return sum(run.known.edge(G.edge_index(a, G.direction_of(a, b))) == UNKNOWN
               for a, b in zip(path, path[1:], strict=False))


def _hindsight(run: Run, opts: Sequence[Cell]) -> dict[Cell, float]:
    """Mean distance to the goal over completions of the unknown walls (the run's fixed
    draws: an unknown edge is open in sample k when its draw is below SAMPLE_OPEN), over the
    samples where the robot's cell reaches the goal."""
    k = run.known
    w, h, n_cells = k.width, k.height, k.width * k.height
    north, east = k.h[1:h, :], k.v[:, 1:w]
    open_n = (north == OPEN) | ((north == UNKNOWN) & (run.draws[0] < SAMPLE_OPEN))
    open_e = (east == OPEN) | ((east == UNKNOWN) & (run.draws[1] < SAMPLE_OPEN))
    s, y, x = np.nonzero(open_n)
    a1 = s * n_cells + y * w + x
    s2, y2, x2 = np.nonzero(open_e)
    a2 = s2 * n_cells + y2 * w + x2
    source = SAMPLES * n_cells  # one node joined to every sample's goal cells
    goals = np.array([g[1] * w + g[0] for g in run.comp.goals])
    a3 = np.full(SAMPLES * len(goals), source)
    b3 = (np.arange(SAMPLES)[:, None] * n_cells + goals[None]).ravel()
    rows = np.concatenate([a1, a2, a3])
    cols = np.concatenate([a1 + w, a2 + 1, b3])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)),
                       shape=(source + 1, source + 1)).tocsr()
    dist = csgraph_shortest(graph, directed=False, unweighted=True, indices=[source])[0]
    dist = (dist[:source] - 1).reshape(SAMPLES, h, w)
    ok = np.isfinite(dist[:, run.cell[1], run.cell[0]])
    return {n: float(dist[ok, n[1], n[0]].mean()) if ok.any() else 0.0 for n in opts}


Pick = Callable[[Run, list[Cell], Cell], Cell]


def _by(score: Callable[[Run, Sequence[Cell]], Mapping[Cell, float]], sign: int) -> Pick:
    def pick(run: Run, opts: list[Cell], planned: Cell) -> Cell:
        s = score(run, opts)
        return min(opts, key=lambda n: (sign * s[n], n != planned))
    return pick


_ORDER_Y = {(0, 1): 0, (1, 0): 1, (0, -1): 2, (-1, 0): 3}

RULES: dict[str, Pick] = {
    "the planner's (+x, +y, -x, -y)": lambda run, opts, planned: planned,
    "+y, +x, -y, -x": lambda run, opts, planned: min(
        opts, key=lambda n: _ORDER_Y[(n[0] - run.cell[0], n[1] - run.cell[1])]),
    "keep the heading": _by(lambda run, opts: {n: float(_heading(run, n)) for n in opts}, -1),
    "turn": _by(lambda run, opts: {n: float(_heading(run, n)) for n in opts}, 1),
    "more shortest paths": _by(_shortest_paths_through, -1),
    "fewer unknown edges on the path": _by(
        lambda run, opts: {n: _unknown_on_path(run, n) for n in opts}, 1),
    f"hindsight ({SAMPLES} completions, p={SAMPLE_OPEN})": _by(_hindsight, 1),
}


def tie_rule(pick: Pick) -> Chooser:
    def choose(run: Run, planned: Cell) -> Cell:
        if run.comp.phase != "search":
            return planned
        opts = tie_options(run)
        return pick(run, opts, planned) if len(opts) > 1 else planned
    return choose


# ----- one maze ---------------------------------------------------------------------------
@dataclass
class MazeFigures:
    seed: int
    ratios: dict[str, float]
    #: per tie of the default run's search: (does the choice matter, extra moves per rule)
    ties: list[tuple[bool, dict[str, int]]]
    #: edges sensed from a cell centre, mean over the cells: line of sight, scan
    seen: tuple[float, float]


def measure(args: tuple[int, int, float, tuple[str, ...]]) -> MazeFigures:
    seed, size, braid, oracles = args
    true = generate(size, size, seed=seed, braid=braid)
    optimal = optimal_moves(true)
    ratios = {"reference (floodfill, line)": checked(Run.begin(true, "floodfill", "line"),
                                                     optimal)}
    for name, pick in RULES.items():
        ratios[f"tie rule: {name}"] = checked(Run.begin(true), optimal, tie_rule(pick))
    scans = scan_table(true)
    ratios["scan: the range detector's view per centre"] = checked(
        Run.begin(true, scans=scans), optimal)
    for o in oracles:
        ratios[ORACLES[o]] = checked(Run.begin(true), optimal, oracle(
            "prove" if o == "prove" else "search", ties_only=o == "ties"))
    return MazeFigures(seed=seed, ratios=ratios, ties=_tie_decisions(true),
                       seen=_edges_seen(true, scans))


def _edges_seen(true: Maze, scans: dict[Cell, tuple[np.ndarray, np.ndarray]]
                ) -> tuple[float, float]:
    def seen(cell: Cell, view: dict[Cell, tuple[np.ndarray, np.ndarray]] | None) -> int:
        known = true.unknown_copy()
        sense_at(true, known, cell, view)
        return known.known_count()
    return (statistics.mean(seen(c, None) for c in scans),
            statistics.mean(seen(c, scans) for c in scans))


def _tie_decisions(true: Maze) -> list[tuple[bool, dict[str, int]]]:
    """The default run, each search tie on its way scored by rollouts."""
    out: list[tuple[bool, dict[str, int]]] = []

    def record(run: Run, planned: Cell) -> Cell:
        opts = tie_options(run) if run.comp.phase == "search" else []
        if len(opts) > 1:
            totals = rollout_totals(run, opts)
            best = min(totals.values())
            out.append((len(set(totals.values())) > 1,
                        {name: totals[pick(run, opts, planned)] - best
                         for name, pick in RULES.items()}))
        return planned

    drive(Run.begin(true), record)
    return out


# ----- report -----------------------------------------------------------------------------
def report(figs: list[MazeFigures], *, size: int, braid: float, seconds: float) -> None:
    figs.sort(key=lambda f: f.seed)
    n = len(figs)
    labels = list(figs[0].ratios)
    ref_label = labels[0]
    col = {lb: [f.ratios[lb] for f in figs] for lb in labels}
    print(f"competition bounds: {n} braided {size}x{size} mazes (braid {braid:g}, seeds 0-"
          f"{n - 1}), lidar sensing, astar unless named; {seconds:.0f} s")
    print("ratio: (search + prove + return moves) / optimal moves; gain: 1 - ratio / the "
          "reference's")
    blocks = [range(i, i + BLOCK) for i in range(0, n - BLOCK + 1, BLOCK)]
    head = f"{'':44} {'median':>7} {'mean':>7} {'gain':>14}"
    if len(blocks) > 1:
        head += f"  gain of the median per {BLOCK} mazes"
    print(head + "\n" + " " * 54 + "median   mean")
    ref_med, ref_mean = statistics.median(col[ref_label]), statistics.mean(col[ref_label])
    for lb in labels:
        med, mean = statistics.median(col[lb]), statistics.mean(col[lb])
        line = (f"{lb:44} {med:7.3f} {mean:7.3f} {100 * (1 - med / ref_med):6.1f} % "
                f"{100 * (1 - mean / ref_mean):5.1f} %")
        if len(blocks) > 1:
            gains = [1 - statistics.median(col[lb][i] for i in b)
                     / statistics.median(col[ref_label][i] for i in b) for b in blocks]
            line += f"  {100 * min(gains):5.1f} to {100 * max(gains):5.1f} %"
        print(line)
    print(f"\nedges sensed from a cell centre, mean over every cell: line of sight "
          f"{statistics.mean(f.seen[0] for f in figs):.1f}, scan "
          f"{statistics.mean(f.seen[1] for f in figs):.1f}")
    ties = [t for f in figs for t in f.ties]
    matter = [extra for m, extra in ties if m]
    print(f"\nthe search's ties in the default runs: {len(ties)} ({len(ties) / n:.1f} per "
          f"maze); the choice changes the total in {len(matter)}")
    if not matter:
        return
    print(f"{'rule':44} {'picks a best move':>17} {'extra moves':>12}")
    for name in RULES:
        hits = sum(extra[name] == 0 for extra in matter) / len(matter)
        print(f"{name:44} {100 * hits:15.0f} % {statistics.mean(e[name] for e in matter):12.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mazebot bench competition_bounds",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=200,
                    help="mazes, seeds 0.. (default 200)")
    ap.add_argument("--size", type=int, default=16)
    ap.add_argument("--braid", type=float, default=0.5)
    ap.add_argument("--oracles", default="ties",
                    help="comma-separated of ties, search, prove (default ties; search and "
                         "prove take about 10 s a maze)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    a = ap.parse_args(argv)
    oracles = tuple(o for o in a.oracles.split(",") if o)
    bad = [o for o in oracles if o not in ORACLES]
    if bad or a.count < 1 or a.jobs < 1 or a.size < 2:
        ap.error(f"--oracles takes ties, search, prove (got {', '.join(bad)})" if bad else
                 "--count and --jobs must be at least 1, --size at least 2")
    t0 = time.perf_counter()
    work = [(s, a.size, a.braid, oracles) for s in range(a.count)]
    with Pool(a.jobs) as pool:
        figs = list(pool.imap_unordered(measure, work))
    report(figs, size=a.size, braid=a.braid, seconds=time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
