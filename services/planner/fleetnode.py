"""A fleet robot's planner on the bus: a **replica** of the fleet's decisions.

Every robot's planner hears every robot's ``odom`` and ``obstacles`` (``bot1/odom``,
``bot2/obstacles``, ...), and once it has the whole fleet's tick k it runs the fleet's
coordinator (:class:`~.fleetdrive.FleetDrive`) on it, robot by robot in robot order, and
publishes its own robot's plan. The coordinator is deterministic, and every replica is fed
the same messages, so every replica takes the same decisions: the reservations are the same
in each, no two robots are ever given one cell, and no message carries them. (A planner per
robot merging what it hears, with nothing to agree on over the bus: the map merge, the
allocation and the reservations are one computation, done N times.)

A robot whose planner dies keeps being simulated and sensed: the others' replicas still get
its ticks, see it stop moving, and lose it by the coordinator's rule. A robot whose inputs
stop (its range detection died and was not restarted) is waited for ``absent_s`` of wall
time (30 s: longer than a restart takes), then left out of the ticks until it comes back
(the replicas may then differ in when: a fault case). A replica never leaves its own robot
out: it waits for its own pipeline.

A tick re-sent by the simulator (its inputs again, byte for byte) is answered with the plan
already published for it.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import gcpace
from mazebot.common import topics as T
from mazebot.common.bus import BaseBus, StopFlag
from mazebot.common.errors import ConfigError
from mazebot.common.messages import Event, Odometry, Plan, WallMap
from mazebot.common.service import add_bus_args, bus_config, run_cli

from .fleet import FLEET_TASKS, FleetResult
from .fleetdrive import FleetDrive

log = logging.getLogger("mazebot.planner")


class FleetPlanner:
    """Robot ``me``'s planner: subscribes on ``bus`` (a session under robot ``me``'s
    namespace) to every robot's inputs and publishes ``me``'s plans."""

    def __init__(self, bus: BaseBus, drive: FleetDrive, me: int, *, absent_s: float = 30.0,
                 keep: int = 8, halt_ns: int | None = None) -> None:
        self.bus = bus
        self.drive = drive
        self.me = me
        self.names = list(drive.names)
        self.n = len(self.names)
        self.absent_s = absent_s
        self.keep = keep
        #: A planner that dies at this stamp (tests and benchmarks of the lost rule).
        self.halt_ns = halt_ns
        self._lock = threading.Lock()
        self._inputs: dict[int, dict[int, list[Odometry | WallMap | None]]] = {}
        self._first_seen: dict[int, float] = {}
        self._plans: dict[int, Plan] = {}
        self.absent: set[int] = set()
        self.over = threading.Event()
        self._pub = bus.publisher(T.PLANNER)
        self._events = bus.publisher(T.EVENTS)
        self._last_answered = -1

    def start(self) -> None:
        # Decoded and checked at the bus's edge, as every service's inputs: a malformed
        # message is logged, counted (bus.rejected) and dropped there.
        for j, ns in enumerate(self.names):
            for slot, topic in ((0, T.ODOM), (1, T.OBSTACLES)):
                self.bus.subscribe(topic, self._receiver(j, slot), namespace=ns)
        self.bus.declare_alive()

    def _receiver(self, j: int, slot: int) -> Callable[[T.Topic, Any], None]:
        def on_message(_topic: T.Topic, msg: Any) -> None:
            self._on_input(j, slot, msg)

        return on_message

    def _on_input(self, j: int, slot: int, msg: Odometry | WallMap) -> None:
        stamp = msg.stamp_ns
        with self._lock:
            if stamp in self._plans:
                if j == self.me and slot == 0:  # the tick re-sent: the same answer
                    self._pub.put(self._plans[stamp])
                return
            if stamp <= self._last_answered:
                return  # a tick answered without this robot: too late for it
            self.absent.discard(j)
            got = self._inputs.setdefault(stamp, {})
            got.setdefault(j, [None, None])[slot] = msg
            self._first_seen.setdefault(stamp, time.monotonic())
            self._try(stamp)

    def _complete(self, stamp: int) -> bool:
        got = self._inputs.get(stamp, {})
        return all(j in got and got[j][0] is not None and got[j][1] is not None
                   for j in range(self.n) if j not in self.absent)

    def _try(self, stamp: int) -> None:
        # Ticks are answered in order: a later one waits for the earlier ones.
        for s in sorted(self._inputs):
            if s > stamp or not self._complete(s):
                break
            self._answer(s)

    def _answer(self, stamp: int) -> None:
        got = self._inputs.pop(stamp)
        self._first_seen.pop(stamp, None)
        plans: dict[int, Plan] = {}
        for j in sorted(got):
            odom, seen = got[j]
            if isinstance(odom, Odometry):
                plans[j] = self.drive.tick(j, odom, seen if isinstance(seen, WallMap) else None)
        self._last_answered = stamp
        mine = plans.get(self.me)
        if self.drive.status and not self.over.is_set():
            self.over.set()
            d = self.drive
            msg = (f"fleet: {d.status} in {d.rounds.rounds} rounds"
                   f"{f', lost {d.lost}' if d.lost else ''}")
            log.info("%s: %s", self.names[self.me], msg)
            self._events.put(Event(stamp_ns=stamp, kind="info", source=self.bus.service,
                                   message=msg))
        if mine is None or (self.halt_ns is not None and stamp >= self.halt_ns):
            return
        self._plans[stamp] = mine
        for old in sorted(self._plans)[:-self.keep]:
            del self._plans[old]
        self._pub.put(mine)

    def check_absent(self) -> None:
        """Leave out of the oldest waiting tick the robots whose inputs have not come
        within ``absent_s``."""
        with self._lock:
            if not self._inputs:
                return
            stamp = min(self._inputs)
            if time.monotonic() - self._first_seen.get(stamp, time.monotonic()) \
                    < self.absent_s:
                return
            got = self._inputs[stamp]
            gone = {j for j in range(self.n) if j not in self.absent and j != self.me
                    and (j not in got or None in got[j])}
            if gone:
                self.absent |= gone
                log.warning("%s: no inputs of %s for tick %d within %.1f s: going on "
                            "without", self.names[self.me],
                            ", ".join(self.names[j] for j in sorted(gone)), stamp,
                            self.absent_s)
            self._try(stamp)

    def run(self, stop: StopFlag) -> int:
        """Until ``stop``: the inputs are handled as they come (in the bus's threads); this
        loop only applies the absent rule."""
        with gcpace.steady():
            self.start()
            while not stop.wait(min(0.2, self.absent_s / 2)):
                self.check_absent()
        return 0

    def summary(self) -> str:
        return (f"{self.names[self.me]} planner: {len(self._plans)} plans kept, "
                f"{sum(self.bus.rejected.values())} malformed")


class ReplicaResult(msgspec.Struct, frozen=True, kw_only=True):
    """What one robot's planner (a replica) holds at its end: the fleet's rounds and what
    its coordinator followed of every robot (``fleet-<robot>.json`` of a run folder)."""

    robot: str
    status: str
    ended_ns: int | None
    distance_m: list[float]
    lost: list[str]
    retreats: int
    conflicts: int
    fleet: FleetResult


def replica_result(p: FleetPlanner, *, sensing: str, optimal_moves: int | None,
                   reachable_edges: int) -> ReplicaResult:
    d = p.drive
    return ReplicaResult(
        robot=p.names[p.me], status=d.status, ended_ns=d.ended_ns,
        distance_m=[round(r.distance_m, 3) for r in d.robots], lost=d.lost,
        retreats=d.retreats, conflicts=len(d.conflict_edges),
        fleet=d.result(sensing=sensing, optimal_moves=optimal_moves,
                       reachable_edges=reachable_edges))


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot fleet planner",
                                description=__doc__.split("\n\n")[0])
    add_bus_args(p)
    p.add_argument("--robot", required=True, help="this planner's robot (its namespace)")
    p.add_argument("--robots", required=True, help="every robot's name, comma separated")
    p.add_argument("--starts", required=True, help="every robot's start cell, 'x,y;x,y;...'")
    p.add_argument("--maze", type=Path, required=True,
                   help="maze file (its size, start and goals; walls come from obstacles)")
    p.add_argument("--planner", default="dstar", help="each robot's planner")
    p.add_argument("--sensing", default="lidar", help="for the result only")
    p.add_argument("--task", choices=FLEET_TASKS, default="map")
    p.add_argument("--lost-after-s", type=float, default=60.0, metavar="S",
                   help="a robot not at its cell after S simulated seconds is lost")
    p.add_argument("--absent-s", type=float, default=30.0, metavar="S",
                   help="go on without a robot whose inputs have not come within S seconds")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write this replica's result here on exit (JSON)")
    return p


def _main(args: argparse.Namespace) -> int:
    from mazebot.common.atomic import write_whole
    from mazebot.common.bus import Bus
    from mazebot.common.mazeio import load_maze

    from .fleet import maze_figures, parse_starts
    from .registry import make_planner

    names = [n for n in args.robots.split(",") if n]
    if args.robot not in names:
        raise ConfigError(f"--robot {args.robot}: not one of --robots {args.robots}")
    me = names.index(args.robot)
    maze = load_maze(args.maze, check_reachable=False)
    starts = parse_starts(args.starts, maze=maze)
    drive = FleetDrive(maze, [make_planner(args.planner) for _ in names], starts,
                       task=args.task, names=names, lost_after_s=args.lost_after_s)
    stop = StopFlag().install()
    cfg = msgspec.structs.replace(bus_config(args), namespace=args.robot)
    with Bus(cfg, "planner") as bus:
        replica = FleetPlanner(bus, drive, me, absent_s=args.absent_s)
        try:
            replica.run(stop)
        finally:
            replica.over.set()
            if args.out is not None:
                optimal_moves, reachable_edges = maze_figures(maze)
                result = replica_result(replica, sensing=args.sensing,
                                        optimal_moves=optimal_moves,
                                        reachable_edges=reachable_edges)
                write_whole(args.out, msgspec.json.encode(result))
            print(replica.summary(), flush=True)
    return 0


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot fleet planner", _main, parser(), argv)
