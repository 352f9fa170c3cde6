"""A physics fleet run's result: :class:`FleetRunResult` (``summary.json``), assembled in
one process from the coordinator and the world, or through Zenoh from what the programs
wrote on exit (each planner's ``fleet-<robot>.json``, the simulator's ``fleet-sim.json``),
and the files and lines made of it."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

import msgspec

from mazebot.common.atomic import write_whole
from mazebot.common.errors import MazebotError
from mazebot.common.maze import Maze
from mazebot.common.messages import Cell
from mazebot.services.planner.fleet import FleetResult

log = logging.getLogger("mazebot.fleet")

#: The services each robot runs from their rows of the pipeline table, as a single robot
#: does (its planner is a replica of the fleet's decisions, the simulator the fleet's one
#: world).
ROBOT_SERVICES = ("range_detect", "controller")

#: The Foxglove layout of a recorded fleet run, beside its ``run.mcap``.
LAYOUT_NAME = "foxglove-layout.json"


class RobotRun(msgspec.Struct, frozen=True, kw_only=True):
    """One robot of a physics fleet run."""

    name: str
    start: Cell
    moves: int
    distance_m: float
    collisions: int
    robot_contacts: int
    lost: bool


class FleetRunResult(msgspec.Struct, frozen=True, kw_only=True):
    """What a physics fleet run did: the rounds (as the grid's :class:`FleetResult`) and
    each robot's body."""

    robots: int
    task: str
    status: str
    done: bool
    sim_time_s: float
    wall_s: float
    rounds: int
    per_robot: list[RobotRun]
    collisions: int
    robot_contacts: int
    conflicts: int
    retreats: int
    lost: list[str]
    fleet: FleetResult


def read_fleet_summary(path: Path) -> FleetRunResult:
    """A fleet run's ``summary.json``; a file that is not one is a MazebotError naming it."""
    try:
        return msgspec.json.decode(path.read_bytes(), type=FleetRunResult)
    except (OSError, msgspec.MsgspecError) as e:
        raise MazebotError(f"{path}: not a fleet run's summary: {e}") from None


def from_programs(planner: object, sim: object, *, task: str, wall_s: float
                  ) -> FleetRunResult:
    """The result of a fleet run through Zenoh from a planner's and the simulator's JSON."""
    from mazebot.services.planner.fleetnode import ReplicaResult
    from mazebot.sim.fleetnode import SimCounters

    rep = msgspec.convert(planner, ReplicaResult)
    counters = msgspec.convert(sim, SimCounters)
    fleet = rep.fleet
    per = [RobotRun(name=r.name, start=r.start, moves=r.moves,
                    distance_m=rep.distance_m[k], collisions=counters.collisions[k],
                    robot_contacts=counters.robot_contacts[k], lost=r.name in rep.lost)
           for k, r in enumerate(fleet.per_robot)]
    status = rep.status or "timeout"
    ended = rep.ended_ns if rep.ended_ns is not None else counters.stamp_ns
    return FleetRunResult(
        robots=len(per), task=task, status=status, done=status == "done",
        sim_time_s=round(ended / 1e9, 3), wall_s=round(wall_s, 3), rounds=fleet.rounds,
        per_robot=per, collisions=sum(p.collisions for p in per),
        robot_contacts=sum(p.robot_contacts for p in per) // 2, conflicts=rep.conflicts,
        retreats=rep.retreats, lost=rep.lost, fleet=fleet)


def write_result(result: FleetRunResult, maze: Maze, out: Path, *, figures: bool,
           known: Maze | None = None,
           trails: Sequence[Sequence[tuple[float, float]]] | None = None) -> None:
    """``summary.json`` (the result) and, with ``figures``, ``run.png`` (each robot's path,
    and trail when known, on the shared map when known) in ``out``."""
    from mazebot.common.figfile import FigureError

    from .figures import plot_fleet

    out.mkdir(parents=True, exist_ok=True)
    write_whole(out / "summary.json", msgspec.json.format(msgspec.json.encode(result)) + b"\n")
    if (out / "run.mcap").exists():
        from mazebot.services.recorder.fleetlayout import fleet_layout

        layout = fleet_layout([p.name for p in result.per_robot])
        write_whole(out / LAYOUT_NAME, json.dumps(layout, indent=1).encode() + b"\n")
    if not figures:
        return
    robots = [(p.name, p.traversed, trails[k] if trails else [])
              for k, p in enumerate(result.fleet.per_robot)]
    try:
        plot_fleet(maze, known, robots, out / "run.png",
                   title=f"{result.robots} robots, {result.task}: {result.status} in "
                         f"{result.rounds} rounds, {result.sim_time_s:g} s simulated")
    except FigureError as e:
        log.warning("%s", e)


def report_fleet(r: FleetRunResult, *, maze: str) -> str:
    """The lines ``mazebot run --robots N`` prints."""
    lines = [f"fleet of {r.robots} on {maze}: {r.task} {r.status} in {r.rounds} rounds, "
             f"{r.sim_time_s:g} s simulated ({r.wall_s:g} s wall); {r.robot_contacts} robot "
             f"contacts, {r.collisions} wall collisions, {r.conflicts} map conflicts"]
    for p in r.per_robot:
        lines.append(f"  {p.name}: from {p.start}, {p.moves} moves, {p.distance_m:g} m"
                     f"{', lost' if p.lost else ''}")
    if r.task == "competition" and r.fleet.proven:
        lines.append(f"  proven; {r.fleet.robot} ran the speed path: {r.fleet.speed_moves} "
                     f"moves (optimal {r.fleet.optimal_moves})")
    return "\n".join(lines)
