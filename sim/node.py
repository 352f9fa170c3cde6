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
import queue
import time
from dataclasses import dataclass
from pathlib import Path

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag, TypedPublisher
from mazebot.common.config import override
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import VelocityCommand
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    run_cli,
    service_config,
)

from .config import SimConfig
from .core import Simulation

log = logging.getLogger("mazebot.sim")

SERVICE = "sim"


@dataclass
class NodeCounters:
    resends: int = 0
    stale_commands: int = 0
    overruns: int = 0


class SimNode:
    """Wires a :class:`Simulation` to the bus (publishers, queryable, command inbox)."""

    def __init__(self, sim: Simulation, bus: Bus) -> None:
        self.sim = sim
        self.bus = bus
        self.counters = NodeCounters()
        bus.subscribe(T.CMD_VEL)
        self.pub_scan = bus.publisher(T.SCAN)
        self.pub_odom = bus.publisher(T.ODOM)
        self.pub_events = bus.publisher(T.EVENTS)
        info = sim.maze.to_info()
        bus.serve(T.MAZE, lambda: info)
        self._cached: list[tuple[TypedPublisher, bytes]] = []

    def publish_tick(self) -> None:
        """Publish the current tick: its scan when one is due, then its odometry."""
        sent = []
        if self.sim.scan_due():
            sent.append((self.pub_scan, self.pub_scan.put(self.sim.scan())))
        sent.append((self.pub_odom, self.pub_odom.put(self.sim.odometry())))
        self._cached = sent

    def republish_tick(self) -> None:
        for pub, data in self._cached:
            pub.put_raw(data)
        self.counters.resends += 1

    def step(self, cmd: VelocityCommand | None) -> None:
        """Apply ``cmd`` (if any), advance one tick, publish events and the new tick."""
        if cmd is not None:
            if self.sim.apply_command(cmd.linear_mps, cmd.angular_radps):
                log.warning("clamped command stamped %d: v=%.3f m/s w=%.3f rad/s (%d so far)",
                            cmd.stamp_ns, cmd.linear_mps, cmd.angular_radps,
                            self.sim.counters.clamped)
        for ev in self.sim.step_tick():
            log.warning("%s", ev.message)
            self.pub_events.put(ev)
        self.publish_tick()

    def run_lockstep(self, stop: StopFlag, *, resend_s: float, max_ticks: int = 0) -> None:
        self.publish_tick()
        last_sent = time.monotonic()
        while not stop.is_set() and not (max_ticks and self.sim.tick >= max_ticks):
            try:
                _, msg = self.bus.inbox.get(timeout=min(0.05, resend_s))
            except queue.Empty:
                if time.monotonic() - last_sent >= resend_s:
                    log.info("no cmd_vel for tick %d within %.1f s: publishing it again",
                             self.sim.tick, resend_s)
                    self.republish_tick()
                    last_sent = time.monotonic()
                continue
            if msg.stamp_ns != self.sim.stamp_ns:
                self.counters.stale_commands += 1
                continue
            self.step(msg)
            last_sent = time.monotonic()

    def run_realtime(self, stop: StopFlag, *, tick_s: float, max_ticks: int = 0) -> None:
        self.publish_tick()
        next_t = time.monotonic()
        while not stop.is_set() and not (max_ticks and self.sim.tick >= max_ticks):
            next_t += tick_s
            latest: VelocityCommand | None = None
            while (left := next_t - time.monotonic()) > 0 and not stop.is_set():
                try:
                    _, latest = self.bus.inbox.get(timeout=min(left, 0.1))
                except queue.Empty:
                    continue
            self.step(latest)
            if time.monotonic() - next_t > tick_s:
                self.counters.overruns += 1
                next_t = time.monotonic()

    def summary(self) -> str:
        c = self.sim.counters
        n = self.counters
        return (f"sim: {c.ticks} ticks, {c.commands} commands ({c.clamped} clamped, "
                f"{self.bus.rejected['cmd_vel']} malformed, {n.stale_commands} stale), "
                f"{c.collisions} collisions, {c.watchdog_stops} watchdog stops, "
                f"{c.scans} scans, {n.resends} resends, {n.overruns} overruns")


def main(cfg: SimConfig, maze: Maze, bus_cfg: BusConfig, *, stop: StopFlag,
         max_ticks: int = 0) -> int:
    """Run the simulator service until ``stop`` (or ``max_ticks`` ticks); exit code."""
    with Bus(bus_cfg, SERVICE) as bus, Simulation(maze, cfg) as sim:
        node = SimNode(sim, bus)
        bus.declare_alive()
        print(f"{SERVICE} ready: maze {maze.name!r} {maze.width}x{maze.height}, "
              f"{cfg.mode}, tick {cfg.tick_s} s, scan {cfg.scan_hz} Hz, odom {cfg.odom}",
              flush=True)
        if cfg.await_services:
            missing = bus.wait_alive(cfg.await_services, timeout_s=cfg.await_timeout_s,
                                     stop=stop)
            if missing:
                log.warning("still missing after %.1f s: %s; starting anyway",
                            cfg.await_timeout_s, ", ".join(sorted(missing)))
        try:
            if cfg.mode == "lockstep":
                node.run_lockstep(stop, resend_s=cfg.resend_s, max_ticks=max_ticks)
            else:
                node.run_realtime(stop, tick_s=cfg.tick_s, max_ticks=max_ticks)
        finally:
            log.info("%s", node.summary())
            print(node.summary(), flush=True)
    return 0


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
    p.add_argument("--resend-s", type=float, default=None,
                   help="lockstep: publish the tick again after this long without a command")
    p.add_argument("--max-ticks", type=int, default=0,
                   help="stop after this many ticks (0: run until stopped)")
    return p


def _main(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "sim.toml", SimConfig)
    cfg = override(cfg, mode=args.time_mode, tick_s=args.tick_s, scan_hz=args.scan_hz,
                   odom=args.odom, seed=args.seed, await_services=args.await_services,
                   resend_s=args.resend_s)
    maze = load_maze(args.maze, check_reachable=False)  # an unsolvable maze is a valid world
    stop = StopFlag().install()
    return main(cfg, maze, bus_config(args), stop=stop, max_ticks=args.max_ticks)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot sim", _main, parser(), argv)
