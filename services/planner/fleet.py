"""A fleet on the grid: N robots explore one maze together, sharing one wall map
(docs/fleet.md). The grid-level counterpart of ``mazebot run --robots N``, as
:func:`~.explore.explore` is of ``mazebot run``.

A **round** is one move (or wait) of every robot. Each round:

1. every robot senses at its cell (as the single robot does: its cell's walls, and with
   LIDAR down open corridors) into what it saw, and that is merged into the **shared map**
   (:func:`merge_walls`: known beats unknown; two robots that disagree on an edge are a
   conflict, counted and left as the map had it, never silently resolved);
2. the task says whether it is done (``reach``: any robot at a goal; ``map``: every edge
   reachable from the start is known; ``competition``: the speed run is over);
3. **targets** are allocated: each robot one, greedy on path cost, with the cells near a
   target already taken made dearer (the robots spread out over the branches instead of
   following one another), computed anew every round since the map changed;
4. each robot plans to its target with its own planner on the shared map and **reserves**
   its next cell (:class:`Reservations`: a robot holds the cell it is in and the one it
   will enter; no two robots ever hold one cell). A robot that meets another head on, in a
   corridor one robot wide, yields by priority (the lower one; robot 1 is the highest): it
   takes a detour around the other if there is one, else backs off into a free
   neighbouring cell; a robot that cannot back off (a dead end) makes the other yield.

A robot that stops (``stall``: killed, stuck) keeps its body in its cell: from the next
round its cell is an obstacle the others plan around, and its target goes to another robot.
(On the bus, its reservations expire after a timeout: :class:`Reservations` is the rule.)
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Literal, get_args

import msgspec
import numpy as np

from mazebot.common import grid as G
from mazebot.common.errors import ConfigError
from mazebot.common.grid import Grid
from mazebot.common.maze import Maze
from mazebot.common.messages import OPEN, UNKNOWN, WALL, Cell
from mazebot.common.sensing import Sensing, check_sensing

from .base import Planner
from .competition import prove_state, speed_path
from .explore import planner_faults, sense

FleetTask = Literal["reach", "map", "competition"]
FLEET_TASKS: tuple[FleetTask, ...] = get_args(FleetTask)
#: The most robots one maze takes (each needs a start cell next to the others).
MAX_ROBOTS = 16
#: Cells near a target already taken cost this much more per cell closer than SPREAD_CELLS.
SPREAD_COST = 3.0
SPREAD_CELLS = 4
#: A fleet state (cells, phase, edges known) seen more often than this ends the run as a
#: deadlock: the robots are going round in circles.
LOOP_REPEATS = 2


class RobotResult(msgspec.Struct, frozen=True, kw_only=True):
    """One robot of a fleet run."""

    name: str
    start: Cell
    traversed: list[Cell]
    moves: int
    #: rounds it stood still while it had somewhere to go (blocked, yielding)
    waits: int
    #: head-on meetings it resolved by yielding (a detour or backing off)
    yields: int
    stalled: bool = False


class FleetResult(msgspec.Struct, frozen=True, kw_only=True):
    """What a fleet did on the grid. Cells are (x, y)."""

    robots: int
    planner: str
    sensing: str
    task: str
    #: "done" (the task), "no_path", "round_limit", "deadlock" (no robot could move for
    #: several rounds, or the robots came back to the same cells with nothing more known,
    #: with the task not done)
    status: str
    done: bool
    #: rounds until the task was done (a round is one move or wait of every robot)
    rounds: int
    #: moves of every robot together
    moves: int
    per_robot: list[RobotResult]
    known_edges: int
    #: edges reachable from the start in the true maze (what ``map`` must know)
    reachable_edges: int
    #: edges two robots saw differently (kept as first known), and head-on meetings
    conflicts: int
    head_on: int
    #: robots in one cell or swapping cells in one round: 0 by construction, counted to
    #: prove it
    robot_contacts: int
    optimal_moves: int | None
    #: reach: the robot that reached the goal; competition: the one that ran the speed run
    robot: str = ""
    proven: bool = False
    speed_path: list[Cell] = msgspec.field(default_factory=list)
    speed_moves: int = 0
    #: rounds per phase (competition: search, prove, return, speed_run)
    phases: dict[str, int] = msgspec.field(default_factory=dict)


def merge_walls(shared: Maze, seen: Maze, *,
                clashes: set[tuple[str, int, int]] | None = None) -> tuple[int, int]:
    """Merge one robot's observations into the shared map: an edge ``seen`` knows and
    ``shared`` does not is copied; one both know differently is a **conflict**, counted and
    left as ``shared`` has it (and, given ``clashes``, added to it as ("h" or "v", row,
    column)). Returns (edges changed, conflicts)."""
    changed = conflicts = 0
    for name, mine, theirs in (("h", shared.h, seen.h), ("v", shared.v, seen.v)):
        known = theirs != UNKNOWN
        new = known & (mine == UNKNOWN)
        clash = known & (mine != UNKNOWN) & (mine != theirs)
        conflicts += int(np.count_nonzero(clash))
        if clashes is not None:
            clashes.update((name, int(j), int(i)) for j, i in zip(*np.nonzero(clash),
                                                                   strict=True))
        changed += int(np.count_nonzero(new))
        mine[new] = theirs[new]
    return changed, conflicts


def round_limit(maze: Maze) -> int:
    """The rounds a fleet may take on ``maze`` before it ends as "round_limit"."""
    return 8 * maze.width * maze.height + 16


def start_cells(true: Maze, n: int) -> list[Cell]:
    """Where ``n`` robots start: robot 1 on the maze's start cell, the others on the cells
    nearest to it, in breadth-first order over the maze's open edges (ties +x, +y, -x, -y):
    the cells next to the start first, then theirs."""
    if not 1 <= n <= MAX_ROBOTS:
        raise ConfigError(f"--robots: {n} is not in 1..{MAX_ROBOTS}")
    order = list(Grid.from_maze(true, unknown_open=False).distances([true.start]))
    if len(order) < n:
        raise ConfigError(f"--robots: {n} robots but only {len(order)} cells reachable "
                          "from the start")
    return order[:n]


def add_fleet_args(p: argparse.ArgumentParser, *, robots_help: str,
                   default: int | None = None) -> None:
    """``--robots N`` and ``--starts CELLS``, for every command that runs a fleet."""
    p.add_argument("--robots", type=int, default=default, metavar="N", help=robots_help)
    p.add_argument("--starts", default=None, metavar="X,Y;X,Y",
                   help="each robot's start cell (default: the maze's start, then the cells "
                        "nearest to it; docs/fleet.md)")


def parse_starts(text: str, *, maze: Maze) -> list[Cell]:
    """``--starts "0,0;0,1"``: one cell per robot, inside the maze, each once."""
    cells: list[Cell] = []
    for x, y in G.parse_cells(text, what="--starts"):
        if not maze.in_bounds((x, y)):
            raise ConfigError(f"--starts: ({x},{y}) is outside the {maze.width}x"
                              f"{maze.height} maze")
        if (x, y) in cells:
            raise ConfigError(f"--starts: ({x},{y}) is given twice")
        cells.append((x, y))
    if not cells:
        raise ConfigError("--starts: no cells")
    return cells


class Reservations:
    """Who holds which cell: each robot its own and at most one next one."""

    def __init__(self) -> None:
        self.here: dict[int, Cell] = {}
        self.next: dict[int, Cell] = {}

    def holder(self, cell: Cell) -> int | None:
        for k, c in self.here.items():
            if c == cell:
                return k
        for k, c in self.next.items():
            if c == cell:
                return k
        return None

    def reserve(self, k: int, cell: Cell) -> bool:
        """Robot ``k`` reserves ``cell`` to enter it; False when another holds it."""
        holder = self.holder(cell)
        if holder is not None and holder != k:
            return False
        self.next[k] = cell
        return True

    def enter(self, k: int) -> None:
        self.here[k] = self.next.pop(k)


def _blocked_copy(known: Maze, cells: Sequence[Cell]) -> Maze:
    """``known`` with every edge into ``cells`` a wall: for a detour around other robots."""
    out = known.copy()
    for c in cells:
        for d in G.DIRECTION_ORDER:
            if out.in_bounds(G.step(c, d)):
                out.set_wall(c, d, WALL)
    return out


def _open_known_cells(known: Maze, start: Cell) -> set[Cell]:
    return set(Grid.from_maze(known, unknown_open=False).distances([start]))


def _frontier(known: Maze, reach: set[Cell]) -> list[Cell]:
    """Cells reachable over known-open edges with a wall still unknown: standing there
    senses it."""
    return [c for c in reach
            if any(known.wall(c, d) == UNKNOWN for d in G.DIRECTION_ORDER
                   if known.in_bounds(G.step(c, d)) or known.wall(c, d) == UNKNOWN)]


def allocate(known: Maze, cells: Sequence[Cell], targets: Sequence[Cell]
             ) -> dict[int, Cell]:
    """One target per robot (robot index -> target; fewer targets than robots leave some
    idle): greedy on path cost over the free-space map, each pick making the targets near
    it dearer (:data:`SPREAD_COST` per cell closer than :data:`SPREAD_CELLS`), so the next
    robot takes another branch."""
    if not targets:
        return {}
    free = Grid.from_maze(known)
    wanted = set(targets)
    dist = [free.distances([c]) for c in cells]
    penalty = dict.fromkeys(targets, 0.0)
    out: dict[int, Cell] = {}
    free_robots = set(range(len(cells)))
    while free_robots and len(out) < len(targets):
        best: tuple[float, int, Cell] | None = None
        for k in sorted(free_robots):
            for t in targets:
                if t in out.values() or t not in dist[k]:
                    continue
                cost = dist[k][t] + penalty[t]
                if best is None or cost < best[0]:
                    best = (cost, k, t)
        if best is None:
            break
        _, k, t = best
        out[k] = t
        free_robots.discard(k)
        near = free.distances([t], depth=SPREAD_CELLS)
        for c, d in near.items():
            if c in wanted:
                penalty[c] += SPREAD_COST * (SPREAD_CELLS - d)
    return out


class _Robot:
    def __init__(self, k: int, start: Cell, planner: Planner) -> None:
        self.k = k
        self.name = f"bot{k + 1}"
        self.cell = start
        self.start = start
        self.planner = planner
        self.traversed = [start]
        self.waits = 0
        self.yields = 0
        self.stalled = False


class FleetRounds:
    """The fleet's decisions round by round, apart from the world that senses and moves:
    the grid's :func:`explore_fleet` senses from the true maze and moves at once, the
    physics fleet (``services.planner.fleetnode``) merges what each robot's range
    detection published and drives the moves before the next round.

    Each round: :meth:`merge` what every robot saw, then :meth:`decide`: it says whether
    the run is over (the status) or which robots enter which cells this round
    (:attr:`entered`; the reservations are taken for them). ``chain`` lets a robot enter a
    cell another leaves in the same round (the grid's); in physics a robot enters only a
    cell that was empty when the round began, so no robot drives into one still turning.
    ``reachable_edges`` (the grid's, from the true maze) lets ``map`` end as soon as every
    edge is known; without it ``map`` ends when no frontier is left."""

    def __init__(self, known: Maze, planners: Sequence[Planner], cells: Sequence[Cell], *,
                 task: FleetTask, reachable_edges: int | None = None, chain: bool = True,
                 stall: dict[int, int] | None = None) -> None:
        self.known = known
        self.robots = [_Robot(k, c, p)
                       for k, (c, p) in enumerate(zip(cells, planners, strict=True))]
        self.task = task
        self.reachable_edges = reachable_edges
        self.chain = chain
        self.stall = dict(stall or {})
        self.start = known.start
        self.goals = tuple(known.goals)
        self.res = Reservations()
        self.res.here = {r.k: r.cell for r in self.robots}
        self.conflicts = self.head_on = self.contacts = 0
        self.phase: str = "search" if task == "competition" else task
        self.phases: dict[str, int] = {}
        self.runner: _Robot | None = None
        self.reacher = ""
        self.spath: list[Cell] = []
        self.rounds = 0
        self.entered: dict[int, Cell] = {}
        self._still = 0
        self._visits: dict[tuple[tuple[Cell, ...], str, int], int] = {}

    def merge(self, seen: Maze, *, clashes: set[tuple[str, int, int]] | None = None) -> None:
        """One robot's observations into the shared map (conflicts counted; ``clashes``
        as :func:`merge_walls`'s)."""
        _, clash = merge_walls(self.known, seen, clashes=clashes)
        self.conflicts += clash

    def lose(self, k: int) -> None:
        """Robot ``k`` stopped (killed, stuck): its body stays in its cell, an obstacle
        from now on, and its target goes to another robot."""
        self.robots[k].stalled = True

    def take_back(self, k: int, cell: Cell) -> None:
        """Robot ``k`` did not leave ``cell`` after all (a wall on the way): it holds that
        cell again and its move is not counted."""
        r = self.robots[k]
        if r.cell != cell:
            r.cell = cell
            if len(r.traversed) > 1 and r.traversed[-2] == cell:
                r.traversed.pop()
            self.res.here[k] = cell

    def decide(self) -> str | None:
        """This round's status when the run is over ("done", "no_path", "deadlock"), else
        None with :attr:`entered` set; then the next round."""
        rounds = self.rounds
        self.entered = {}
        known, robots, goals = self.known, self.robots, self.goals
        phase = self.phase
        # --- is the task done? --------------------------------------------------------------
        if phase == "reach":
            at_goal = [r for r in robots if r.cell in goals and not r.stalled]
            if at_goal:
                self.reacher = at_goal[0].name
                return "done"
        elif phase == "map":
            reach = _open_known_cells(known, self.start)
            if (self.reachable_edges is not None
                    and _edges_known(known, self.start) >= self.reachable_edges) \
                    or not _frontier(known, reach):
                return "done"
        else:
            phase, self.runner, self.spath, over = _competition_phase(
                phase, robots, known, self.start, goals, self.runner, self.spath,
                self.phases, rounds)
            self.phase = phase
            if over:
                return "done"
            if phase == "no_path":
                return "no_path"
        # --- who goes where -----------------------------------------------------------------
        for r in robots:
            if not r.stalled and self.stall.get(r.k) == rounds:
                r.stalled = True
        live = [r for r in robots if not r.stalled]
        bodies = [r.cell for r in robots if r.stalled]
        plan_map = _blocked_copy(known, bodies) if bodies else known
        runner, spath = self.runner, self.spath
        wants = _targets(phase, live, plan_map, known, self.start, goals, runner, spath)
        if phase == "map" and live and not wants:
            # What is still unknown lies behind a stopped robot's body: the live robots
            # have mapped all they can reach (the result's known edges say how much).
            return "done"
        paths: dict[int, list[Cell]] = {}
        for r in live:
            goal = wants.get(r.k)
            if goal is None or goal == r.cell:
                continue
            if r is runner:
                # Home and the speed run over known-open edges only, as a single robot's.
                path = (spath[spath.index(r.cell):] if phase == "speed_run" and
                        r.cell in spath and not bodies else
                        G.shortest_path(plan_map, r.cell, [goal], unknown_open=False))
            else:
                with planner_faults(r.planner):
                    path = (r.planner.plan(plan_map, r.cell, (goal,)) if not bodies
                            else G.shortest_path(plan_map, r.cell, [goal]))
            if path and len(path) > 1:
                paths[r.k] = path
        if phase in ("reach", "search") and not paths and live:
            return "no_path"
        before = {r.k: r.cell for r in live}
        moved, h = _move(live, paths, self.res, plan_map, chain=self.chain)
        self.entered = {r.k: r.cell for r in live if r.cell != before[r.k]}
        self.head_on += h
        self.contacts += _contacts(robots)
        self._still = 0 if moved or not paths else self._still + 1
        # The same robots in the same cells, in the same phase, with nothing more known:
        # a third time is a loop (robots swinging to and fro), not progress.
        state = (tuple(r.cell for r in robots), phase, known.known_count())
        if moved:  # standing still is the other counter's
            self._visits[state] = self._visits.get(state, 0) + 1
        if self._still >= 4 or self._visits.get(state, 0) > LOOP_REPEATS:
            return "deadlock"
        self.rounds += 1
        return None

    def result(self, status: str, *, planner: str, sensing: str,
               optimal_moves: int | None, reachable_edges: int) -> FleetResult:
        per = [RobotResult(name=r.name, start=r.start, traversed=r.traversed,
                           moves=len(r.traversed) - 1, waits=r.waits, yields=r.yields,
                           stalled=r.stalled) for r in self.robots]
        competition = self.task == "competition"
        return FleetResult(
            robots=len(self.robots), planner=planner, sensing=sensing, task=self.task,
            status=status, done=status == "done", rounds=self.rounds,
            moves=sum(p.moves for p in per), per_robot=per,
            known_edges=self.known.known_count(), reachable_edges=reachable_edges,
            conflicts=self.conflicts, head_on=self.head_on, robot_contacts=self.contacts,
            optimal_moves=optimal_moves,
            robot=self.runner.name if self.runner is not None else self.reacher,
            proven=competition and status == "done",
            speed_path=self.spath if competition else [],
            speed_moves=max(len(self.spath) - 1, 0) if competition else 0,
            phases=self.phases)


def fleet_starts(true: Maze, n: int, starts: Sequence[Cell] | None) -> list[Cell]:
    """The robots' start cells (``starts``, else :func:`start_cells`), each reachable."""
    cells = list(starts) if starts is not None else start_cells(true, n)
    if len(cells) != n:
        raise ConfigError(f"--starts: {len(cells)} cells for {n} robots")
    open_true = _open_known_cells(true, true.start)
    for c in cells:
        if c not in open_true:
            raise ConfigError(f"--starts: ({c[0]},{c[1]}) cannot be reached from the start")
    return cells


def explore_fleet(true: Maze, planners: Sequence[Planner], *, sensing: Sensing = "lidar",
                  task: FleetTask = "map", starts: Sequence[Cell] | None = None,
                  max_rounds: int | None = None,
                  stall: dict[int, int] | None = None) -> FleetResult:
    """Explore ``true`` with one robot per planner (see the module's doc). ``stall``:
    robot index -> the round it stops at (a robot killed or stuck), for tests of the
    release rule."""
    check_sensing(sensing)
    if task not in FLEET_TASKS:
        raise ConfigError(f"--task: {task!r} is not one of {', '.join(FLEET_TASKS)}")
    cells = fleet_starts(true, len(planners), starts)
    optimal_moves, reachable_edges = maze_figures(true)
    fleet = FleetRounds(true.unknown_copy(), planners, cells, task=task,
                        reachable_edges=reachable_edges, stall=stall)
    limit = max_rounds if max_rounds is not None else round_limit(true)
    status = "round_limit"
    while fleet.rounds <= limit:
        for r in fleet.robots:
            if not r.stalled:
                seen = fleet.known.copy()
                sense(true, seen, r.cell, sensing)
                fleet.merge(seen)
        over = fleet.decide()
        if over is not None:
            status = over
            break
    fleet.rounds = min(fleet.rounds, limit)
    return fleet.result(status, planner=planners[0].name, sensing=sensing,
                        optimal_moves=optimal_moves, reachable_edges=reachable_edges)


def maze_figures(true: Maze) -> tuple[int | None, int]:
    """What a fleet's result says of the true maze: its optimal moves (None: no path) and
    the edges reachable from its start."""
    optimal = G.shortest_path(true, true.start, tuple(true.goals), unknown_open=False)
    return (len(optimal) - 1 if optimal else None,
            _edges_of(true, _open_known_cells(true, true.start)))


def _edges_of(maze: Maze, cells: set[Cell]) -> int:
    """Edges touching ``cells`` (their four sides, each edge once)."""
    edges = {G.edge_index(c, d) for c in cells for d in G.DIRECTION_ORDER}
    return len(edges)


def _edges_known(known: Maze, start: Cell) -> int:
    reach = _open_known_cells(known, start)
    return sum(known.edge(e) != UNKNOWN
               for e in {G.edge_index(c, d) for c in reach for d in G.DIRECTION_ORDER})


def _competition_phase(phase: str, robots: list[_Robot], known: Maze, start: Cell,
                       goals: tuple[Cell, ...], runner: _Robot | None, spath: list[Cell],
                       phases: dict[str, int], rounds: int
                       ) -> tuple[str, _Robot | None, list[Cell], bool]:
    """The competition's phase after this round's sensing: search until any robot stands
    at a goal, prove with the shared map, then the robot nearest the start returns and runs
    the speed path."""
    live = [r for r in robots if not r.stalled]
    for _ in range(4):
        if phase == "search" and any(r.cell in goals for r in live):
            phases["search"] = rounds
            phase = "prove"
        elif phase == "prove":
            proof = prove_state(known, start, goals)
            if proof.free_moves < 0:
                return "no_path", runner, spath, False
            if not proof.proven:
                break
            phases["prove"] = rounds - phases.get("search", 0)
            spath = speed_path(known, start, goals) or []
            closed = Grid.from_maze(known, unknown_open=False)
            back = closed.distances([start])
            runner = min(live, key=lambda r: (back.get(r.cell, 1 << 30), r.k))
            phase = "return"
        elif phase == "return" and runner is not None and runner.cell == start:
            phases["return"] = rounds - phases["search"] - phases["prove"]
            phase = "speed_run"
        elif phase == "speed_run" and runner is not None and runner.cell in goals:
            phases["speed_run"] = rounds - sum(phases.values())
            return phase, runner, spath, True
        else:
            break
    return phase, runner, spath, False


def _targets(phase: str, live: list[_Robot], plan_map: Maze, known: Maze, start: Cell,
             goals: tuple[Cell, ...], runner: _Robot | None, spath: list[Cell]
             ) -> dict[int, Cell]:
    """Where each robot heads this round (absent: it stays, or steps aside if asked)."""
    if phase in ("reach", "search"):
        # Every robot makes for the goal on the shared map: what one finds, all know.
        out = {}
        for r in live:
            path = G.shortest_path(plan_map, r.cell, goals)
            if path:
                out[r.k] = path[-1]
        if phase == "search" and len(live) > 1:
            # The others spread over the unknown instead of queueing behind robot 1.
            front = _frontier(known, _open_known_cells(known, start))
            rest = allocate(plan_map, [r.cell for r in live[1:]], front)
            out.update({live[i + 1].k: t for i, t in rest.items()})
        return out
    if phase == "map":
        front = _frontier(known, _open_known_cells(known, start))
        got = allocate(plan_map, [r.cell for r in live], front)
        return {live[i].k: t for i, t in got.items()}
    if phase == "prove":
        proof = prove_state(known, start, goals)
        cand = list(dict.fromkeys(c for e in proof.candidates for c in e))
        got = allocate(plan_map, [r.cell for r in live], cand)
        return {live[i].k: t for i, t in got.items()}
    assert runner is not None
    # The runner goes home, then drives the proven path; every other robot parks off the
    # cells it will drive (the nearest free cell for each, over known-open edges).
    target = start if phase == "return" else spath[-1]
    way = G.shortest_path(known, runner.cell, [target], unknown_open=False) or []
    keep = set(way) | set(spath)
    out = {runner.k: target}
    taken = {r.cell for r in live if r.k != runner.k and r.cell not in keep}
    for r in live:
        if r.k == runner.k or r.cell not in keep:
            continue
        # A spot it can get to: not past another parked robot.
        around = [o.cell for o in live if o.k != r.k]
        closed = Grid.from_maze(_blocked_copy(plan_map, around), unknown_open=False)
        spot = next((c for c in closed.distances([r.cell])
                     if c not in keep and c not in taken), None)
        if spot is not None:
            out[r.k] = spot
            taken.add(spot)
    return out


def _move(live: list[_Robot], paths: dict[int, list[Cell]], res: Reservations,
          plan_map: Maze, *, chain: bool = True) -> tuple[bool, int]:
    """One round of moves under the reservations (``chain``: also into a cell another
    robot leaves this round). Returns (anyone moved, head-on meetings)."""
    by_k = {r.k: r for r in live}
    want = {k: p[1] for k, p in paths.items()}
    head_on = 0
    # Two robots that want each other's cell (a head-on meeting in a corridor) resolve it
    # by priority: the lower one yields, by a detour if there is one, else by backing off
    # into a free neighbour; if it cannot (a dead end), the other yields. A robot in the
    # way that is going nowhere steps aside (off the mover's path); one that cannot (a
    # stalled robot, a dead end) makes the mover take a detour.
    for k in sorted(want):
        other = next((o for o, c in res.here.items() if c == want[k] and o != k), None)
        if other is None or k not in want:
            continue
        facing = want.get(other) == res.here[k]
        standing = other not in want
        if not (facing or standing):
            continue  # the other moves on this round: follow it
        head_on += facing
        order = [max(k, other), min(k, other)] if facing else [other, k]
        # The one that can get off the other's way yields (priority decides when both can);
        # if neither can, the lower one backs off along the way, making room.
        for strict in (True, False):
            step = None
            for loser in order:
                winner = k if loser == other else other
                r = by_k.get(loser)
                if r is None:
                    continue  # a stalled robot cannot yield
                # A mover held up by a robot that stands still only takes a detour: to
                # back off would hand the way to no one (and swing to and fro).
                detour_only = standing and loser == k
                step = _yield_step(r, paths.get(loser), res, plan_map,
                                   keep_off=set(paths.get(winner, [])), strict=strict,
                                   detour_only=detour_only)
                if step is not None:
                    want[r.k] = step
                    r.yields += 1
                    break
            if step is not None:
                break
    moved = False
    pending = dict(want)
    occupied = set(res.here.values())
    for _ in range(len(pending) + 1):  # a chain moves front first
        progress = False
        for k in sorted(pending):
            r = by_k[k]
            if not chain and pending[k] in occupied:
                continue
            if not res.reserve(k, pending[k]):
                continue
            del pending[k]
            res.enter(k)
            r.cell = res.here[k]
            r.traversed.append(r.cell)
            moved = progress = True
        if not progress:
            break
    for k in pending:
        by_k[k].waits += 1
    return moved, head_on


def _yield_step(r: _Robot, path: list[Cell] | None, res: Reservations, plan_map: Maze, *,
                keep_off: set[Cell], strict: bool, detour_only: bool = False) -> Cell | None:
    """The cell a yielding robot steps to: the first of a detour around the other robots
    if one exists, else (not ``detour_only``) a free open neighbour off the other robot's
    way (``keep_off``); unless ``strict``, else any free open neighbour. None when there is
    none."""
    others = [c for k, c in res.here.items() if k != r.k]
    if path:
        detour = G.shortest_path(_blocked_copy(plan_map, others), r.cell, [path[-1]])
        if detour and len(detour) > 1 and detour[1] not in keep_off:
            return detour[1]
    if detour_only:
        return None
    free = [G.step(r.cell, d) for d in G.DIRECTION_ORDER
            if plan_map.in_bounds(G.step(r.cell, d)) and plan_map.wall(r.cell, d) == OPEN
            and G.step(r.cell, d) not in others]
    off = [c for c in free if c not in keep_off]
    if off:
        return off[0]
    return free[0] if free and not strict else None


def _contacts(robots: list[_Robot]) -> int:
    """Robots sharing a cell after a round (the reservations make it 0)."""
    cells = [r.cell for r in robots]
    return len(cells) - len(set(cells))


__all__ = ["FleetResult", "FleetRounds", "RobotResult", "explore_fleet", "fleet_starts",
           "maze_figures",
           "merge_walls", "start_cells", "allocate", "FLEET_TASKS"]
