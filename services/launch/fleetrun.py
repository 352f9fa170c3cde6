"""A fleet in physics, in one process (``mazebot run --robots N``, ``mazebot.run(...,
robots=N)``): N robots in one pybullet world, each with its own range detection and
controller under its own namespace (``bot1/``, ``bot2/``, ...), one coordinator
(``services.planner.fleetdrive``) answering every robot's tick with its plan.

Each robot's pipeline is the single robot's services from the pipeline table, on the
in-memory bus under the robot's namespace, built by the same ``thread(ctx)`` as a single
robot's stack; the simulator is one world shared by the robots' clocks
(``sim.fleetclock``). The single-robot run is untouched by any of it.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

from mazebot.common import pipeline as P
from mazebot.common.bus import StopFlag
from mazebot.common.config import deploy_path, load_config, override
from mazebot.common.errors import ConfigError, MazebotError
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import Cell
from mazebot.common.node import ClockNode
from mazebot.services.planner.fleet import (
    FLEET_TASKS,
    FleetTask,
    fleet_starts,
    maze_figures,
)
from mazebot.services.planner.fleetdrive import FleetDrive
from mazebot.services.planner.fleetnode import FleetPlanner
from mazebot.services.planner.registry import make_planner

from .config import StackConfig
from .fleetresult import ROBOT_SERVICES, FleetRunResult, RobotRun, write_result
from .inproc import ThreadLauncher, _Context, _Worker, run_until
from .result import BusName, Record

log = logging.getLogger("mazebot.fleet")


def run_fleet(maze: Maze, *, robots: int, planner: str = "dstar", sensing: str = "lidar",
              task: FleetTask = "map", starts: Sequence[Cell] | None = None,
              cfg: StackConfig | None = None, out: Path | None = None,
              timeout_s: float = 600.0, lost_after_s: float = 60.0,
              halt: dict[str, float] | None = None, absent_s: float = 5.0,
              figures: bool = True, record: Record = "full", bus: BusName = "memory",
              kill: dict[str, float] | None = None) -> FleetRunResult:
    """Run a fleet of ``robots`` in physics on the in-memory bus until its task is done
    (or no path, a deadlock, ``timeout_s`` of wall time). With ``out``, ``summary.json``
    (the result) and (``figures``) ``run.png`` are written there, and with ``record``
    "full" every message of every robot to ``run.mcap`` (one file, each robot's keys their
    own channels); "none" writes nothing. ``bus`` "zenoh": every program a process under
    supervisord through the run's authenticated router (``out`` then required; ``kill``:
    robot name -> the simulated second its planner's process gets SIGKILL). ``halt``:
    robot name -> the simulated second its planner stops answering (a planner killed
    mid-run: the robot is lost, the others finish the task); ``absent_s``: how long the
    world waits for a robot's command before it steps without that robot (wall
    seconds)."""
    from mazebot.sim.config import SimConfig
    from mazebot.sim.fleet import FleetSimulation
    from mazebot.sim.fleetclock import RobotClock, SharedWorld

    if task not in FLEET_TASKS:
        raise ConfigError(f"--task: {task!r} is not one of {', '.join(FLEET_TASKS)}")
    cells = fleet_starts(maze, robots, starts)
    base = cfg or StackConfig()
    base = msgspec.structs.replace(base, sensing=sensing, planner=planner)
    names = [f"bot{k + 1}" for k in range(robots)]
    if bus == "zenoh":
        if out is None:
            raise ConfigError("a fleet through zenoh needs a run folder (out)")
        return _through_zenoh(maze, names, cells, planner=planner, sensing=sensing,
                              task=task, cfg=base, out=out, timeout_s=timeout_s,
                              lost_after_s=lost_after_s, absent_s=absent_s,
                              record=record, figures=figures, kill=kill)
    router = MemoryRouter()
    first_stop, last_stop = StopFlag(), StopFlag()
    # Every robot's planner is a replica of the fleet's decisions (services.planner.
    # fleetnode); the first one's coordinator is the one the result is read from.
    drives = [FleetDrive(maze, [make_planner(planner) for _ in names], cells, task=task,
                         names=names, lost_after_s=lost_after_s) for _ in names]
    drive = drives[0]
    sim_cfg = override(load_config(deploy_path("sim.toml"), SimConfig), mode="lockstep",
                       scan_hz=base.scan_hz, odom=base.odom, max_sim_s=base.max_sim_s)
    workers: list[_Worker] = []
    if record == "none":
        out = None
    rec_stop = StopFlag()
    recorder: _Worker | None = None
    t0 = time.perf_counter()
    with FleetSimulation(maze, sim_cfg, cells, names=names) as sim:
        world = SharedWorld(sim, absent_s=absent_s)
        targets: list[tuple[str, Callable[[], int]]] = []
        replicas: list[FleetPlanner] = []
        if out is not None and record == "full":
            from mazebot.services.recorder.fleetrec import fleet_recorder

            # Subscribed now, before any clock: nothing published is missed.
            recorder = _Worker("recorder", fleet_recorder(
                router, names, out / "run.mcap", stop=rec_stop, foxglove=True,
                metadata={"maze": maze.name, "planner": planner, "sensing": sensing,
                          "task": task, "mode": "lockstep",
                          "starts": ";".join(f"{x},{y}" for x, y in cells)}))
            recorder.start()
        for k, ns in enumerate(names):
            launcher = ThreadLauncher(msgspec.structs.replace(
                base, namespace=ns, services=list(ROBOT_SERVICES)), out or Path("."), maze)
            launcher.router, launcher.first_stop, launcher.last_stop = \
                router, first_stop, last_stop
            for name in ROBOT_SERVICES:
                ctx = _Context(launcher, P.find(name), log.info)
                targets.append((f"{ns}/{name}",
                                importlib.import_module(P.find(name).module).thread(ctx)))
            halt_s = (halt or {}).get(ns)
            replica = FleetPlanner(MemoryBus(router, "planner", namespace=ns), drives[k], k,
                                   halt_ns=None if halt_s is None else round(halt_s * 1e9))
            replicas.append(replica)
            targets.append((f"{ns}/planner", run_until(replica.bus, replica.run, first_stop)))
            clock = ClockNode(RobotClock(world, k), MemoryBus(router, "sim", namespace=ns),
                              lockstep=True, tick_s=sim_cfg.tick_s,
                              resend_s=sim_cfg.resend_s,
                              await_services=["range_detect", "planner", "controller"],
                              await_timeout_s=30.0, max_sim_s=sim_cfg.max_sim_s,
                              announce=False)
            world.wakers[k] = clock.wake
            targets.append((f"{ns}/sim", run_until(clock.bus, clock.run, first_stop)))
        for name, target in targets:
            w = _Worker(name, target)
            workers.append(w)
            w.start()
        try:
            failed = _wait(replicas[0].over, workers, first_stop, timeout_s)
        finally:
            first_stop.set()
            world.stop()
            last_stop.set()
            for w in workers:
                w.join(timeout=30)
            # Last: it keeps every message the others published while they stopped.
            rec_stop.set()
            if recorder is not None:
                recorder.join(timeout=60)
        if recorder is not None and (recorder.error is not None or recorder.code):
            failed = failed or f"recorder stopped: {recorder.error or f'exit {recorder.code}'}"
        if failed is not None:
            raise MazebotError(f"fleet run: {failed}")
        wall = time.perf_counter() - t0
        # The run ends at the tick the coordinator saw its outcome (the world may have
        # stepped on while the threads stopped).
        sim_s = (drive.ended_ns if drive.ended_ns is not None else sim.stamp_ns) / 1e9
        counters = list(sim.counters)
    optimal_moves, reachable_edges = maze_figures(maze)
    fleet = drive.result(sensing=sensing, optimal_moves=optimal_moves,
                         reachable_edges=reachable_edges)
    per = [RobotRun(name=r.name, start=r.start, moves=r.moves,
                    distance_m=round(drive.robots[k].distance_m, 3),
                    collisions=counters[k].collisions,
                    robot_contacts=counters[k].robot_contacts, lost=drive.robots[k].lost)
           for k, r in enumerate(fleet.per_robot)]
    status = drive.status or "timeout"
    result = FleetRunResult(
        robots=robots, task=task, status=status, done=status == "done",
        sim_time_s=round(sim_s, 3), wall_s=round(wall, 3), rounds=fleet.rounds,
        per_robot=per, collisions=sum(p.collisions for p in per),
        # each contact is one onset between two robots, counted by both
        robot_contacts=sum(p.robot_contacts for p in per) // 2,
        conflicts=len(drive.conflict_edges), retreats=drive.retreats, lost=drive.lost,
        fleet=fleet)
    if out is not None:
        write_result(result, maze, out, figures=figures, known=drive.rounds.known,
               trails=[r.trail for r in drive.robots])
    return result


def _through_zenoh(maze: Maze, names: list[str], cells: list[Cell], *, planner: str,
                   sensing: str, task: FleetTask, cfg: StackConfig, out: Path,
                   timeout_s: float, lost_after_s: float, absent_s: float, record: Record,
                   figures: bool, kill: dict[str, float] | None) -> FleetRunResult:
    from .fleetzenoh import run_fleet_zenoh

    result = run_fleet_zenoh(maze, names=names, starts=cells, planner=planner,
                             sensing=sensing, task=task, cfg=cfg, out=out,
                             timeout_s=timeout_s, lost_after_s=lost_after_s,
                             absent_s=absent_s, record=record == "full", kill=kill)
    write_result(result, maze, out, figures=figures)
    return result


def _wait(over: threading.Event, workers: list[_Worker], stop: StopFlag,
          timeout_s: float) -> str | None:
    """Until the coordinator has an outcome, a service stopped (its failure), or the
    timeout; polls the threads between waits on the outcome."""
    deadline = time.monotonic() + timeout_s
    while not over.wait(0.2):
        for w in workers:
            if not w.is_alive():
                why = f"{type(w.error).__name__}: {w.error}" if w.error else f"exit {w.code}"
                return f"{w.service} stopped: {why}"
        if time.monotonic() > deadline:
            log.warning("fleet run: no outcome within %.0f s", timeout_s)
            return None
    return None
