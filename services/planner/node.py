"""The planner service: odom + obstacles in, one Plan per tick out.

``mazebot planner [--maze FILE] [--planner seed|astar|dstar|floodfill] [--diagonal]
[--config deploy/planner.toml]`` plus the bus flags. The maze file gives only the size, cell
size, start and goals (the walls come from ``obstacles``). On start the node fetches the
latched wall map (``topics.MAP``, served by range_detect) so a restarted planner picks up
where it was. In lockstep it answers tick k when ``odom`` k and ``obstacles`` k have both
arrived, and republishes its cached answer when the simulator resends a tick; in realtime it
answers each ``odom`` with the latest ``obstacles`` (if any came yet).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import msgspec
from mazebot.common import topics
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.lockstep import TickJoiner
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import WallMap
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    lockstep_flag,
    run_cli,
    service_config,
)

from .registry import PLANNERS, make_planner
from .tracker import Tracker

log = logging.getLogger("mazebot.planner")


class PlannerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """deploy/planner.toml."""

    planner: str = "seed"
    diagonal: bool = False
    arrive_tol_m: float = 0.1
    maze: str = ""
    lockstep: bool = True
    fetch_map_timeout_s: float = 2.0


def main(cfg: PlannerConfig, bus_cfg: BusConfig, *, stop: StopFlag) -> int:
    maze = load_maze(cfg.maze or None, check_reachable=False)
    planner = make_planner(cfg.planner, diagonal=cfg.diagonal)
    tracker = Tracker(maze, planner, arrive_tol_m=cfg.arrive_tol_m)
    # Lockstep: tick k needs odom k and obstacles k. Realtime: every odom is answered, with
    # the latest obstacles if any came (else the latched or the all-unknown map).
    joiner = (TickJoiner(["odom", "obstacles"], trigger="odom") if cfg.lockstep else
              TickJoiner(["odom"], lockstep=False, trigger="odom", optional=["obstacles"]))
    bad_maps = 0
    with Bus(bus_cfg, "planner") as bus:
        bus.subscribe_many((topics.ODOM, topics.OBSTACLES))  # keeps publication order
        plans = bus.publisher(topics.PLANNER)
        events = bus.publisher(topics.EVENTS)
        latched = bus.fetch(topics.MAP, timeout_s=cfg.fetch_map_timeout_s,
                            best=lambda m: m.version)
        last_map: list[WallMap] = []
        if latched is not None:
            try:
                tracker.update_map(latched)
                last_map.append(latched)
                log.info("picked up the latched wall map (version %d)", latched.version)
            except ValueError as e:
                log.warning("ignoring the latched wall map: %s", e)
        # The planner answers for the map it plans on too, so a restarted range_detect can
        # pick up where it was (the newest version wins when both answer).
        bus.serve(topics.MAP, lambda: last_map[-1] if last_map else None)
        bus.declare_alive()
        print(f"planner ready: {planner.name}{' diagonal' if cfg.diagonal else ''}, maze "
              f"{maze.name} {maze.width}x{maze.height}, goals {list(maze.goals)}", flush=True)
        for topic, msg in bus.messages(stop):
            ready = joiner.add(topic.name, msg)
            if ready is None:
                continue
            if ready.repeat:
                plans.put_raw(joiner.cached(ready.stamp_ns))
                continue
            obstacles = ready.inputs.get("obstacles")
            if obstacles is not None:
                try:
                    tracker.update_map(obstacles)
                    last_map[:] = [obstacles]
                except ValueError as e:
                    bad_maps += 1
                    log.warning("dropped obstacles stamped %d (%d so far): %s",
                                obstacles.stamp_ns, bad_maps, e)
            out = tracker.step(ready.inputs["odom"], stamp_ns=ready.stamp_ns)
            joiner.answered(ready.stamp_ns, plans.put(out.plan))
            for ev in out.events:
                log.info("%s: %s", ev.kind, ev.message)
                events.put(ev)
    log.info("stopped after %d plans (%d searches)", plans.sent, planner.searches)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot planner", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=None, help="default deploy/planner.toml")
    p.add_argument("--maze", default=None,
                   help="maze file: size, cell size, start and goals (default the seed maze)")
    p.add_argument("--planner", choices=sorted(PLANNERS), default=None)
    p.add_argument("--diagonal", action="store_true", default=None,
                   help="allow diagonal moves through known-open corners")
    p.add_argument("--arrive-tol-m", type=float, default=None)
    add_mode_args(p)
    add_bus_args(p)
    return p


def _run(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "planner.toml", PlannerConfig)
    cfg = override(cfg, maze=args.maze, planner=args.planner, diagonal=args.diagonal,
                   arrive_tol_m=args.arrive_tol_m, lockstep=lockstep_flag(args))
    return main(cfg, bus_config(args), stop=StopFlag().install())


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot planner", _run, parser(), argv)
