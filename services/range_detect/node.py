"""``mazebot range_detect``: scans and odometry in, the wall map out on ``obstacles``.

Tick k: the simulator publishes ``scan`` k (on scan ticks) then ``odom`` k. Each ``odom`` is
answered with one ``obstacles`` WallMap stamped k, built after integrating the scan stamped k
if it came first; a scan that comes after its odometry is integrated at the next tick (the
pose of its own tick is kept for it). A re-sent tick gets the cached answer (the runtime's),
and a re-sent scan is not integrated twice. Bad input is rejected, counted by reason and
logged; the map is unchanged and the tick is still answered. The service serves the
``map`` queryable and picks it up on start, so a restarted range_detect or planner goes on
where it was. The maze file gives only the size, cell size, start and goals, never the walls.
"""

from __future__ import annotations

import argparse
import logging
from collections import Counter, OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.checks import Bounds
from mazebot.common.config import override
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import LaserScan, Odometry, WallMap
from mazebot.common.node import Node, NodeSpec, ServiceCore, Tick
from mazebot.common.sensing import Sensing
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    lockstep_flag,
    run_cli,
    service_config,
)
from mazebot.common.threadctx import ThreadContext

from .core import MODES, RangeDetector, RejectedInput
from .params import DetectorParams

log = logging.getLogger("mazebot.range_detect")
SERVICE = "range_detect"

SPEC = NodeSpec(name=SERVICE, trigger=T.ODOM, companions=(T.SCAN,), outputs=(T.OBSTACLES,),
                serves=(T.MAP,), fetches=(T.MAP,))


class RangeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``deploy/range_detect.toml``."""

    sensing: Sensing = "cell"
    #: Lockstep answers each tick once (cached repeats); false: realtime, answer every odom.
    lockstep: bool = True
    fetch_map_timeout_s: float = 2.0
    detector: DetectorParams = msgspec.field(default_factory=DetectorParams)


class RangeService(ServiceCore):
    """The range detector as a pipeline step."""

    spec = SPEC

    def __init__(self, detector: RangeDetector, *, keep: int = 16) -> None:
        self.detector = detector
        self.keep = keep
        self.rejected: Counter[str] = Counter()
        self.latest: WallMap | None = None
        self._poses: OrderedDict[int, Odometry] = OrderedDict()

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        odom: Odometry = tick["odom"]
        self._poses[tick.stamp_ns] = odom  # for a scan of this tick that comes late
        while len(self._poses) > self.keep:
            self._poses.popitem(last=False)
        for scan in tick.late:
            pose = self._poses.get(scan.stamp_ns)
            if pose is None:
                self.rejected["late"] += 1
                log.warning("%s: a scan stamped %d came too late to pair (%d so far)",
                            SERVICE, scan.stamp_ns, self.rejected["late"])
                continue
            log.info("%s: scan stamped %d came after its odometry", SERVICE, scan.stamp_ns)
            self._integrate(scan, pose)
        scan = tick.get("scan")
        if scan is not None:
            self._integrate(scan, odom)
        self.latest = self.detector.wallmap(tick.stamp_ns)
        return [self.latest]

    def _integrate(self, scan: LaserScan, odom: Odometry) -> None:
        try:
            self.detector.update(scan, odom)
        except RejectedInput as e:
            self.rejected[e.reason] += 1
            log.warning("%s: rejected scan/pose stamped %d (%s, %d so far): %s", SERVICE,
                        scan.stamp_ns, e.reason, self.rejected[e.reason], e)

    def state(self, q: T.Queryable) -> msgspec.Struct | None:
        return self.latest or self.detector.wallmap(0)

    def restore(self, q: T.Queryable, msg: Any) -> None:
        det = self.detector
        if (msg.width, msg.height) != (det.map.width, det.map.height):
            log.warning("%s: ignoring a latched %dx%d map for this %dx%d maze", SERVICE,
                        msg.width, msg.height, det.map.width, det.map.height)
            return
        det.restore(msg)
        log.info("%s: picked up the latched wall map (version %d, %d edges known)", SERVICE,
                 msg.version, det.known())

    def bounds(self) -> Bounds:
        return Bounds.of(self.detector.map)

    def describe(self) -> str:
        d = self.detector
        return f"{d.mode} sensing on a {d.map.width}x{d.map.height} maze"

    def summary(self) -> str:
        d = self.detector
        return (f"range_detect: map version {d.version}, {d.known()} edges known, "
                f"{d.integrated} scans integrated, rejected {dict(self.rejected) or 'none'}")


def build(cfg: RangeConfig, maze: Maze) -> RangeService:
    return RangeService(RangeDetector(maze.width, maze.height, maze.cell_size_m, cfg.sensing,
                                      params=cfg.detector, start=maze.start, goals=maze.goals))


def main(cfg: RangeConfig, bus_cfg: BusConfig, *, maze_path: Path | None = None,
         stop: StopFlag | None = None) -> int:
    """Run the service until ``stop`` (SIGINT/SIGTERM by default); returns the exit code."""
    stop = stop or StopFlag().install()
    service = build(cfg, load_maze(maze_path, check_reachable=False))
    with Bus(bus_cfg, SERVICE) as bus:
        return Node(service, bus, lockstep=cfg.lockstep,
                    fetch_timeout_s=cfg.fetch_map_timeout_s).run(stop)


def load(path: Path | None = None, **changes: Any) -> RangeConfig:
    """The service's config from ``path`` (default the shipped one), with overrides."""
    return override(service_config(path, "range_detect.toml", RangeConfig), **changes)


def _run(args: argparse.Namespace) -> int:
    cfg = load(args.config, sensing=args.sensing, lockstep=lockstep_flag(args))
    return main(cfg, bus_config(args), maze_path=args.maze)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot range_detect", description=__doc__.splitlines()[0])
    p.add_argument("--maze", type=Path, default=None,
                   help="maze file, used for its size, cell size, start and goals only "
                        "(default: the seed maze)")
    p.add_argument("--sensing", choices=MODES, default=None,
                   help="cell: the seed's four walls of the current cell; lidar: every edge "
                        "in range (default from the config)")
    p.add_argument("--config", type=Path, default=None,
                   help="service TOML (default deploy/range_detect.toml)")
    add_mode_args(p)
    add_bus_args(p)
    return p


def node(ctx: ThreadContext) -> Node:
    """Range detection's node in a process of several services (common.pipeline)."""
    cfg = load(ctx.config_path(), sensing=ctx.stack.sensing,
               lockstep=ctx.stack.mode == "lockstep")
    return Node(build(cfg, ctx.maze), ctx.bus(), lockstep=cfg.lockstep, announce=False,
                fetch_timeout_s=cfg.fetch_map_timeout_s)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """Range detection as a thread of an in-process stack (common.pipeline)."""
    n = node(ctx)
    return ctx.loop(n.bus, n.run)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot range_detect", _run, parser(), argv)
