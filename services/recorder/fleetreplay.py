"""``mazebot fleet replay FILE --robot botk``: a fleet recording replayed into one robot's
planner, offline: every robot's recorded ``odom`` and ``obstacles`` are put, in file order,
on an in-memory bus where a fresh replica of robot k's planner
(:class:`~mazebot.services.planner.fleetnode.FleetPlanner`) answers them; its plans are
compared, byte for byte, with the plans robot k's planner published in the run.

A replica takes the same decisions as in the run (it is deterministic and gets the same
inputs), so a difference is a bug in the planner, or a recording that is not the run's.
The fleet's layout (robots, start cells, task, planner) is in the recording's metadata.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import msgspec

from mazebot.common import topics as T
from mazebot.common.errors import MazebotError
from mazebot.common.maze import Maze
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.messages import MazeInfo, decode
from mazebot.common.recording import add_max_chunk_arg, iter_records, open_bag
from mazebot.services.planner.fleet import FLEET_TASKS, FleetTask, parse_starts
from mazebot.services.planner.fleetdrive import FleetDrive
from mazebot.services.planner.fleetnode import FleetPlanner
from mazebot.services.planner.registry import make_planner


class FleetReplay(msgspec.Struct, frozen=True, kw_only=True):
    """How a replayed robot's plans compare with its recorded ones."""

    robot: str
    recorded: int
    replayed: int
    matched: int
    #: The stamp (ns) of the first plan that differs, if any.
    first_difference_ns: int | None = None
    #: Replayed plans of ticks after the last recorded plan (a run's last tick, answered
    #: while the recorder stopped): nothing recorded to compare them with.
    beyond_recording: int = 0

    @property
    def same(self) -> bool:
        return self.matched == self.recorded == self.replayed


def replay_fleet_planner(path: str | Path, robot: str, *,
                         max_chunk_bytes: int | None = None) -> FleetReplay:
    """Replay the recording ``path`` into a fresh replica of ``robot``'s planner."""
    bag = open_bag(path) if max_chunk_bytes is None else \
        open_bag(path, max_chunk_bytes=max_chunk_bytes)
    records = list(iter_records(bag))
    meta = {k: v for rec in bag.metadata.values() for k, v in rec.items()}
    names = [n for n in meta.get("namespace", "").split(",") if n]
    if len(names) < 1 or "starts" not in meta:
        raise MazebotError(f"{bag.path}: not a fleet recording (no robots and start cells "
                           "in its metadata)")
    if robot not in names:
        raise MazebotError(f"--robot {robot}: not a robot of {bag.path} ({', '.join(names)})")
    task = meta.get("task", "map")
    if task not in FLEET_TASKS:
        raise MazebotError(f"{bag.path}: task {task!r} in its metadata is not a fleet's")
    info = next((decode(r.data, MazeInfo) for r in records
                 if r.topic == T.MAZE.key(names[0])), None)
    if info is None:
        raise MazebotError(f"{bag.path}: no recorded maze ({T.MAZE.key(names[0])})")
    maze = Maze.from_info(info)
    starts = parse_starts(meta.get("starts", ""), maze=maze)
    planner = meta.get("planner", "dstar")
    t: FleetTask = task
    drive = FleetDrive(maze, [make_planner(planner) for _ in names], starts, task=t,
                       names=names)
    router = MemoryRouter()
    bus = MemoryBus(router, "planner", namespace=robot)
    replayed: list[bytes] = []
    bus.subscribe_raw(T.PLANNER.key(robot), lambda _k, data, _ts: replayed.append(data))
    replica = FleetPlanner(bus, drive, names.index(robot))
    replica.start()
    wanted = {T.ODOM.key(n) for n in names} | {T.OBSTACLES.key(n) for n in names}
    recorded: list[bytes] = []
    for r in records:
        if r.topic in wanted:
            router.put(r.topic, r.data)
        elif r.topic == T.PLANNER.key(robot):
            recorded.append(r.data)
    bus.close()
    # A tick re-sent in the run was answered again with the same bytes: compare the
    # distinct answers, in order.
    rec, rep = _distinct(recorded), _distinct(replayed)
    beyond = 0
    if rec:
        last = decode(rec[-1], T.PLANNER.type).stamp_ns
        kept = [p for p in rep if decode(p, T.PLANNER.type).stamp_ns <= last]
        beyond, rep = len(rep) - len(kept), kept
    matched = 0
    first = None
    for a, b in zip(rec, rep, strict=False):
        if a != b:
            first = decode(a, T.PLANNER.type).stamp_ns
            break
        matched += 1
    return FleetReplay(robot=robot, recorded=len(rec), replayed=len(rep), matched=matched,
                       first_difference_ns=first, beyond_recording=beyond)


def _distinct(seq: list[bytes]) -> list[bytes]:
    out: list[bytes] = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot fleet replay", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("recording", type=Path, help="a fleet run's run.mcap")
    p.add_argument("--robot", required=True, help="the robot whose planner to replay")
    add_max_chunk_arg(p)
    a = p.parse_args(argv)
    try:
        r = replay_fleet_planner(a.recording, a.robot,
                                 max_chunk_bytes=round(a.max_chunk_mib * 2**20))
    except MazebotError as e:
        print(f"mazebot fleet replay: error: {e}", file=sys.stderr)
        return 2
    print(f"{r.robot}: {r.matched} of {r.recorded} recorded plans replayed identically "
          f"({r.replayed} replayed"
          + (f", and {r.beyond_recording} of ticks after the recording's last plan"
             if r.beyond_recording else "") + ")"
          + (f"; first difference at {r.first_difference_ns / 1e9:.1f} s"
             if r.first_difference_ns is not None else ""))
    return 0 if r.same else 1
