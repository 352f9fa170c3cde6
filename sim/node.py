"""``mazebot sim``: the simulator service. Publishes ``scan`` (on scan ticks) then ``odom``
for every tick, ``events`` on each collision onset, serves the true maze, obeys ``cmd_vel``.

Lockstep: tick k is published, the sim waits for ``cmd_vel`` stamped k, applies it, steps to
k + 1. When no command for the current tick comes within ``resend_s`` of wall-clock time,
tick k's messages are published again unchanged (byte for byte), so a restarted service can
pick the pipeline up. Realtime: one tick per ``tick_s`` of wall-clock time, applying the
latest command received; the watchdog stops the robot after ``watchdog_s`` of simulation
time without a command.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import VelocityCommand
from mazebot.common.node import ClockCore, ClockNode, NodeSpec
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    run_cli,
    service_config,
)
from mazebot.common.threadctx import ThreadContext

from .config import SimConfig, check_maze_size

if TYPE_CHECKING:  # pybullet prints a banner on import: not for `mazebot sim --help`
    from .core import Simulation

log = logging.getLogger("mazebot.sim")

SERVICE = "sim"

SPEC = NodeSpec(name=SERVICE, trigger=T.CMD_VEL, outputs=(T.SCAN, T.ODOM, T.EVENTS),
                serves=(T.MAZE,))


class SimService(ClockCore):
    """A :class:`Simulation` as the pipeline's clock: each tick's scan (when one is due)
    then odometry; collision events as they start."""

    spec = SPEC

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self._info = sim.maze.to_info()
        self.stale_commands = 0

    @property
    def stamp_ns(self) -> int:
        return self.sim.stamp_ns

    @property
    def tick(self) -> int:
        return self.sim.tick

    def first(self) -> Sequence[msgspec.Struct]:
        if not self.sim.scan_due():
            return [self.sim.odometry()]
        odom = msgspec.structs.replace(self.sim.odometry(), with_scan=True)
        return [self.sim.scan(), odom]

    def advance(self, command: VelocityCommand | None) -> Sequence[msgspec.Struct]:
        if command is not None:
            if self.sim.apply_command(command.linear_mps, command.angular_radps):
                log.warning("clamped command stamped %d: v=%.3f m/s w=%.3f rad/s (%d so far)",
                            command.stamp_ns, command.linear_mps, command.angular_radps,
                            self.sim.counters.clamped)
        events = self.sim.step_tick()
        for ev in events:
            log.warning("%s", ev.message)
        return [*events, *self.first()]

    def state(self, q: T.Queryable) -> msgspec.Struct | None:
        return self._info

    def describe(self) -> str:
        m, cfg = self.sim.maze, self.sim.cfg
        return (f"maze {m.name!r} {m.width}x{m.height}, {cfg.mode}, tick {cfg.tick_s} s, "
                f"scan {cfg.scan_hz} Hz, odom {cfg.odom}")


def clock_node(sim: Simulation, bus: BaseBus, *, max_ticks: int = 0,
               announce: bool = True) -> ClockNode:
    """The simulator's runtime on ``bus``, configured from ``sim.cfg``."""
    cfg = sim.cfg
    return ClockNode(SimService(sim), bus, lockstep=cfg.mode == "lockstep", tick_s=cfg.tick_s,
                     resend_s=cfg.resend_s, await_services=cfg.await_services,
                     await_timeout_s=cfg.await_timeout_s, max_ticks=max_ticks,
                     max_sim_s=cfg.max_sim_s,
                     ack=T.RECORDER_ACK if cfg.recorder_lag_s > 0 else None,
                     ack_lag_s=cfg.recorder_lag_s, announce=announce)


def summary(node: ClockNode) -> str:
    c = node.clock.sim.counters if isinstance(node.clock, SimService) else None
    n = node.clock_counters
    assert c is not None
    return (f"sim: {c.ticks} ticks, {c.commands} commands ({c.clamped} clamped, "
            f"{node.bus.rejected['cmd_vel']} malformed, {n.stale} stale), "
            f"{c.collisions} collisions, {c.watchdog_stops} watchdog stops, "
            f"{c.scans} scans, {n.resends} resends, {n.overruns} overruns")


def main(cfg: SimConfig, maze: Maze, bus_cfg: BusConfig, *, stop: StopFlag,
         max_ticks: int = 0) -> int:
    """Run the simulator service until ``stop`` (or ``max_ticks`` ticks); exit code."""
    from .core import Simulation

    with Bus(bus_cfg, SERVICE) as bus, Simulation(maze, cfg) as sim:
        node = clock_node(sim, bus, max_ticks=max_ticks)
        try:
            return node.run(stop)
        finally:
            line = summary(node)
            log.info("%s", line)
            print(line, flush=True)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot sim", description=__doc__.split("\n\n")[0])
    add_bus_args(p)
    p.add_argument("--maze", type=Path, default=None,
                   help="maze file (default: the shipped seed maze)")
    p.add_argument("--config", type=Path, default=None, help="default deploy/sim.toml")
    add_mode_args(p)
    p.add_argument("--tick-s", type=float, default=None, help="tick length, seconds")
    p.add_argument("--scan-hz", type=float, default=None, help="scans per second (10 or 5)")
    p.add_argument("--odom", choices=("truth", "wheel"), default=None)
    p.add_argument("--seed", type=int, default=None, help="LIDAR noise seed")
    p.add_argument("--await", dest="await_services", action="extend", nargs="+",
                   metavar="NAME", default=None,
                   help="services whose liveliness to wait for before tick 0")
    p.add_argument("--await-timeout-s", type=float, default=None, metavar="S",
                   help="start anyway when they are not all there after S seconds")
    p.add_argument("--resend-s", type=float, default=None,
                   help="lockstep: publish the tick again after this long without a command")
    p.add_argument("--recorder-lag-s", type=float, default=None, metavar="S",
                   help="lockstep: step only while the recorder has acknowledged a tick at "
                        "most S simulated seconds old (0: do not wait for it)")
    p.add_argument("--max-sim-s", type=float, default=None, metavar="S",
                   help="stop stepping at this simulated time and say so (0: no limit)")
    p.add_argument("--max-ticks", type=int, default=0,
                   help="stop after this many ticks (0: run until stopped)")
    return p


def _main(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "sim.toml", SimConfig)
    cfg = override(cfg, mode=args.time_mode, tick_s=args.tick_s, scan_hz=args.scan_hz,
                   odom=args.odom, seed=args.seed, await_services=args.await_services,
                   await_timeout_s=args.await_timeout_s, resend_s=args.resend_s,
                   recorder_lag_s=args.recorder_lag_s, max_sim_s=args.max_sim_s)
    maze = load_maze(args.maze, check_reachable=False)  # an unsolvable maze is a valid world
    check_maze_size(maze.width, maze.height, source=f"--maze {maze.source}")
    stop = StopFlag().install()
    return main(cfg, maze, bus_config(args), stop=stop, max_ticks=args.max_ticks)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """The simulator as a thread of an in-process stack (common.pipeline); its world is
    built in the thread (pybullet's client belongs to the thread that made it)."""
    from mazebot.common.config import load_config

    from .core import Simulation

    stack = ctx.stack
    cfg = override(load_config(ctx.config_path(), SimConfig), mode=stack.mode,
                   scan_hz=stack.scan_hz, odom=stack.odom,
                   await_services=stack.await_services,
                   await_timeout_s=stack.await_timeout_s, recorder_lag_s=ctx.recorder_lag_s,
                   max_sim_s=stack.max_sim_s)
    maze = ctx.maze

    def run() -> int:
        bus = ctx.bus()
        with Simulation(maze, cfg) as sim:
            return ctx.loop(bus, clock_node(sim, bus, announce=False).run)()

    return run


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot sim", _main, parser(), argv)
