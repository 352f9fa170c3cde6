"""The planner service: odom + obstacles in, one Plan per tick out.

``mazebot planner [--maze FILE] [--planner seed|astar|dstar|floodfill] [--diagonal]
[--config deploy/planner.toml]`` plus the bus flags. The maze file gives only the size, cell
size, start and goals (the walls come from ``obstacles``). On start the node fetches the
latched wall map (``topics.MAP``, served by range_detect) so a restarted planner picks up
where it was, and it serves the map it plans on, so a restarted range_detect can too. In
lockstep it answers tick k when ``odom`` k and ``obstacles`` k have both arrived; in realtime
it answers each ``odom`` with the latest ``obstacles`` (if any came yet).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.checks import Bounds
from mazebot.common.config import override
from mazebot.common.maze import Maze
from mazebot.common.mazeio import load_maze
from mazebot.common.messages import WallMap
from mazebot.common.node import Node, NodeSpec, ServiceCore, Tick
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    lockstep_flag,
    run_cli,
    service_config,
)
from mazebot.common.threadctx import ThreadContext

from .competition import OBJECTIVE_HELP, OBJECTIVES, TASKS, Competition, Objective, Task
from .registry import PLANNERS, make_planner
from .tracker import Tracker

log = logging.getLogger("mazebot.planner")

SPEC = NodeSpec(name="planner", trigger=topics.ODOM, joined=(topics.OBSTACLES,),
                outputs=(topics.PLANNER, topics.EVENTS), serves=(topics.MAP,),
                fetches=(topics.MAP,))


class PlannerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """deploy/planner.toml."""

    planner: str = "seed"
    diagonal: bool = False
    arrive_tol_m: float = 0.1
    maze: str = ""
    lockstep: bool = True
    fetch_map_timeout_s: float = 2.0
    #: "reach" (stop at the goal) or "competition" (search, prove, return, speed run).
    task: Task = "reach"
    #: speed run: a segment's end is reached within this distance (m) of its centre.
    corner_tol_m: float = 0.05
    #: competition: prove and drive the fewest "cells" or the fastest in "time".
    objective: Objective = "cells"


class PlannerService(ServiceCore):
    """The tracker (plan, replan, arrival) as a pipeline step."""

    spec = SPEC

    def __init__(self, cfg: PlannerConfig, maze: Maze) -> None:
        self.cfg = cfg
        self.maze = maze
        self.planner = make_planner(cfg.planner, diagonal=cfg.diagonal)
        mission = Competition(self.planner, start=maze.start, goals=maze.goals,
                              objective=cfg.objective) if cfg.task == "competition" else None
        self.tracker = Tracker(maze, self.planner, arrive_tol_m=cfg.arrive_tol_m,
                               mission=mission, corner_tol_m=cfg.corner_tol_m)
        self.last_map: WallMap | None = None
        self.bad_maps = 0
        self.plans = 0

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        obstacles: WallMap | None = tick.get("obstacles")
        if obstacles is not None:
            try:
                self.tracker.update_map(obstacles)
                self.last_map = obstacles
            except ValueError as e:
                self.bad_maps += 1
                log.warning("dropped obstacles stamped %d (%d so far): %s",
                            obstacles.stamp_ns, self.bad_maps, e)
        out = self.tracker.step(tick["odom"], stamp_ns=tick.stamp_ns)
        for ev in out.events:
            log.info("%s: %s", ev.kind, ev.message)
        self.plans += 1
        return [out.plan, *out.events]

    def state(self, q: topics.Queryable) -> msgspec.Struct | None:
        return self.last_map

    def restore(self, q: topics.Queryable, msg: Any) -> None:
        try:
            self.tracker.update_map(msg)
        except ValueError as e:
            log.warning("ignoring the latched wall map: %s", e)
            return
        self.last_map = msg
        log.info("picked up the latched wall map (version %d)", msg.version)

    def bounds(self) -> Bounds:
        return Bounds.of(self.maze)

    def describe(self) -> str:
        m = self.maze
        return (f"{self.planner.name}{' diagonal' if self.cfg.diagonal else ''}, task "
                f"{self.cfg.task}, maze "
                f"{m.name} {m.width}x{m.height}, goals {list(m.goals)}")

    def summary(self) -> str:
        return (f"planner: {self.plans} plans, {self.planner.searches} searches, "
                f"{self.bad_maps} bad maps")


def build(cfg: PlannerConfig) -> PlannerService:
    # Walls come from obstacles: an unsolvable maze file is still a valid one to plan on.
    return PlannerService(cfg, load_maze(cfg.maze or None, check_reachable=False))


def main(cfg: PlannerConfig, bus_cfg: BusConfig, *, stop: StopFlag) -> int:
    service = build(cfg)
    with Bus(bus_cfg, "planner") as bus:
        return Node(service, bus, lockstep=cfg.lockstep,
                    fetch_timeout_s=cfg.fetch_map_timeout_s).run(stop)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot planner", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=None, help="default deploy/planner.toml")
    p.add_argument("--maze", default=None,
                   help="maze file: size, cell size, start and goals (default the seed maze)")
    p.add_argument("--planner", choices=sorted(PLANNERS), default=None)
    p.add_argument("--diagonal", action="store_true", default=None,
                   help="allow diagonal moves through known-open corners")
    p.add_argument("--arrive-tol-m", type=float, default=None)
    p.add_argument("--task", choices=TASKS, default=None,
                   help="reach: stop at the goal; competition: search, prove, return, speed run")
    p.add_argument("--objective", choices=OBJECTIVES, default=None, help=OBJECTIVE_HELP)
    add_mode_args(p)
    add_bus_args(p)
    return p


def load(path: Path | None = None, **changes: Any) -> PlannerConfig:
    """The planner's config from ``path`` (default the shipped one), with overrides."""
    return override(service_config(path, "planner.toml", PlannerConfig), **changes)


def _run(args: argparse.Namespace) -> int:
    cfg = load(args.config, maze=args.maze, planner=args.planner, diagonal=args.diagonal,
               arrive_tol_m=args.arrive_tol_m, lockstep=lockstep_flag(args), task=args.task,
               objective=args.objective)
    return main(cfg, bus_config(args), stop=StopFlag().install())


def node(ctx: ThreadContext) -> Node:
    """The planner's node in a process of several services (common.pipeline): on the
    maze's geometry (its walls come from obstacles)."""
    stack = ctx.stack
    cfg = load(ctx.config_path(), planner=stack.planner, diagonal=stack.diagonal,
               lockstep=stack.mode == "lockstep", task=stack.task, objective=stack.objective)
    return Node(PlannerService(cfg, ctx.maze), ctx.bus(), lockstep=cfg.lockstep,
                announce=False, fetch_timeout_s=cfg.fetch_map_timeout_s)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """The planner as a thread of an in-process stack (common.pipeline)."""
    n = node(ctx)
    return ctx.loop(n.bus, n.run)


def cli(argv: list[str] | None = None) -> int:
    return run_cli("mazebot planner", _run, parser(), argv)
