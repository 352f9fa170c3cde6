"""``mazebot range_detect``: scans and odometry in, the wall map out on ``obstacles``.

Subscribes ``scan`` and ``odom``; answers every odom tick with one ``obstacles`` WallMap
stamped like it (lockstep, see :mod:`.ticks`); serves the ``map`` queryable (the current
WallMap) so a restarted planner picks up where it was. The maze file gives only the size,
cell size, start and goals, never the walls.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Literal

import msgspec
from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.mazeio import load_maze
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    lockstep_flag,
    run_cli,
    service_config,
)

from .core import MODES, RangeDetector
from .params import DetectorParams
from .ticks import RangeTicks

log = logging.getLogger("mazebot.range_detect")
SERVICE = "range_detect"


class RangeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``deploy/range_detect.toml``."""

    sensing: Literal["cell", "lidar"] = "cell"
    #: Lockstep answers each tick once (cached repeats); false: realtime, answer every odom.
    lockstep: bool = True
    fetch_map_timeout_s: float = 2.0
    detector: DetectorParams = msgspec.field(default_factory=DetectorParams)


def main(cfg: RangeConfig, bus_cfg: BusConfig, *, maze_path: Path | None = None,
         stop: StopFlag | None = None) -> int:
    """Run the service until ``stop`` (SIGINT/SIGTERM by default); returns the exit code."""
    stop = stop or StopFlag().install()
    maze = load_maze(maze_path, check_reachable=False)  # size, start and goals only
    det = RangeDetector(maze.width, maze.height, maze.cell_size_m, cfg.sensing,
                        params=cfg.detector, start=maze.start, goals=maze.goals)
    ticks = RangeTicks(det, lockstep=cfg.lockstep)
    with Bus(bus_cfg, SERVICE) as bus:
        bus.subscribe_many((T.SCAN, T.ODOM))
        pub = bus.publisher(T.OBSTACLES)
        # A restarted range_detect picks up the map it had published (the planner keeps a
        # copy and answers too; the newest version wins).
        latched = bus.fetch(T.MAP, timeout_s=cfg.fetch_map_timeout_s, best=lambda m: m.version)
        if latched is not None:
            if (latched.width, latched.height) == (maze.width, maze.height):
                det.restore(latched)
                log.info("%s: picked up the latched wall map (version %d, %d edges known)",
                         SERVICE, latched.version, det.known())
            else:
                log.warning("%s: ignoring a latched %dx%d map for this %dx%d maze", SERVICE,
                            latched.width, latched.height, maze.width, maze.height)
        bus.serve(T.MAP, lambda: ticks.latest or det.wallmap(0))
        bus.declare_alive()
        log.info("%s: %s sensing on a %dx%d maze (%g m cells), %s", SERVICE, cfg.sensing,
                 maze.width, maze.height, maze.cell_size_m,
                 "lockstep" if cfg.lockstep else "realtime")
        print(f"{SERVICE} ready", flush=True)
        for topic, msg in bus.messages(stop):
            if topic is T.SCAN:
                ticks.on_scan(msg)
            elif topic is T.ODOM:
                data = ticks.on_odom(msg)
                if data is not None:
                    pub.put_raw(data)
        log.info("%s: stopping; map version %d, %d edges known, %d scans integrated, "
                 "rejected %s", SERVICE, det.version, det.known(), det.integrated,
                 dict(ticks.rejected) or "none")
    return 0


def _run(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "range_detect.toml", RangeConfig)
    cfg = override(cfg, sensing=args.sensing,
                   lockstep=lockstep_flag(args))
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


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot range_detect", _run, parser(), argv)
