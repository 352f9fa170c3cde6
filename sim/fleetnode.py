"""``mazebot fleet sim``: the fleet's simulator as a process: one world, one lockstep clock
per robot, each on a session of its own under its robot's namespace (identity ``sim``).

Each clock is the single robot's (``sim.fleetclock``): it awaits its robot's services, then
publishes that robot's ticks and obeys its ``cmd_vel``. On exit the counters of every robot
(wall collisions, robot contacts, ticks) are written to ``--summary`` as JSON, for the run's
``summary.json``.
"""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path

import msgspec

from mazebot.common.atomic import write_whole
from mazebot.common.bus import Bus, StopFlag
from mazebot.common.config import override
from mazebot.common.grid import parse_cells
from mazebot.common.node import ClockNode
from mazebot.common.service import add_bus_args, bus_config, run_cli, service_config

from .config import SimConfig, check_maze_size

log = logging.getLogger("mazebot.sim")


class SimCounters(msgspec.Struct, frozen=True, kw_only=True):
    """What the fleet's world counted, per robot (``summary.json`` takes it)."""

    names: list[str]
    ticks: int
    stamp_ns: int
    collisions: list[int]
    robot_contacts: list[int]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot fleet sim", description=__doc__.split("\n\n")[0])
    add_bus_args(p)
    p.add_argument("--maze", type=Path, required=True, help="maze file")
    p.add_argument("--robots", required=True, help="robot names, comma separated")
    p.add_argument("--starts", required=True, help="start cells, 'x,y;x,y;...'")
    p.add_argument("--config", type=Path, default=None, help="default deploy/sim.toml")
    p.add_argument("--await", dest="await_services", nargs="*",
                   default=["range_detect", "planner", "controller"],
                   help="each robot's services to wait for before tick 0")
    p.add_argument("--absent-s", type=float, default=5.0, metavar="S",
                   help="step without a robot whose command has not come within S seconds")
    p.add_argument("--summary", type=Path, default=None, metavar="FILE",
                   help="write the counters here on exit (JSON)")
    return p


def _main(args: argparse.Namespace) -> int:
    from mazebot.common.mazeio import load_maze

    from .fleet import FleetSimulation
    from .fleetclock import RobotClock, SharedWorld

    cfg = override(service_config(args.config, "sim.toml", SimConfig), mode="lockstep")
    maze = load_maze(args.maze, check_reachable=False)
    check_maze_size(maze.width, maze.height, source=f"--maze {maze.source}")
    names = [n for n in args.robots.split(",") if n]
    starts = parse_cells(args.starts)  # checked against the maze by FleetSimulation
    base = bus_config(args)
    stop = StopFlag().install()
    buses = [Bus(msgspec.structs.replace(base, namespace=ns), "sim") for ns in names]
    with FleetSimulation(maze, cfg, starts, names=names) as sim:
        world = SharedWorld(sim, absent_s=args.absent_s)
        threads: list[threading.Thread] = []
        errors: list[BaseException] = []
        try:
            for b in buses:
                b.__enter__()
            clocks = [ClockNode(RobotClock(world, k), buses[k], lockstep=True,
                                tick_s=cfg.tick_s, resend_s=cfg.resend_s,
                                await_services=args.await_services,
                                await_timeout_s=cfg.await_timeout_s, max_sim_s=cfg.max_sim_s,
                                announce=k == 0) for k in range(len(names))]
            world.wakers = {k: c.wake for k, c in enumerate(clocks)}

            def run(clock: ClockNode) -> None:
                try:
                    clock.run(stop)
                except BaseException as e:  # noqa: BLE001 - ends the process below
                    errors.append(e)
                    log.exception("%s failed", clock.bus.ns)
                    stop.set()

            threads = [threading.Thread(target=run, args=(c,), name=f"clock-{c.bus.ns}",
                                        daemon=True) for c in clocks]
            for t in threads:
                t.start()
            stop.wait()
        finally:
            world.stop()
            for t in threads:
                t.join(timeout=10)
            for b in buses:
                b.close()
            if args.summary is not None:
                counters = SimCounters(
                    names=names, ticks=sim.tick, stamp_ns=sim.stamp_ns,
                    collisions=[c.collisions for c in sim.counters],
                    robot_contacts=[c.robot_contacts for c in sim.counters])
                write_whole(args.summary, msgspec.json.encode(counters))
            print(f"fleet sim: {sim.tick} ticks, collisions "
                  f"{[c.collisions for c in sim.counters]}, robot contacts "
                  f"{[c.robot_contacts for c in sim.counters]}", flush=True)
    return 1 if errors else 0


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot fleet sim", _main, parser(), argv)
