"""The controller node: ``odom`` + ``planner`` in, one ``cmd_vel`` per tick out.

Lockstep (default): tick k is answered once, when ``odom`` k and ``planner`` k have both
arrived, with a ``cmd_vel`` stamped k; a re-sent tick gets the cached answer again.
Realtime: each ``odom`` is answered with the latest plan (zero command before the first plan;
the core's watchdog stops the robot when the plan goes stale). Entering the watchdog stop is
reported once on ``events`` (kind ``timeout``). A step that raises is an ``error`` event (the
runtime's) and this node answers it with a zero command after resetting the controller.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.messages import Event, Odometry, Plan, VelocityCommand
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

from .core import ControlInputs, Controller, ControllerConfig

SERVICE = "controller"

SPEC = NodeSpec(name=SERVICE, trigger=T.ODOM, joined=(T.PLANNER,), outputs=(T.CMD_VEL,))


class ControllerService(ServiceCore):
    """The PID controller as a pipeline step."""

    spec = SPEC

    def __init__(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self.controller = Controller(cfg)

    def step(self, tick: Tick) -> Sequence[msgspec.Struct]:
        odom: Odometry = tick["odom"]
        plan: Plan | None = tick.get("planner")
        before = self.controller.mode
        cmd = self.controller.step(ControlInputs.from_messages(tick.stamp_ns, odom, plan))
        out: list[msgspec.Struct] = [cmd.to_message(tick.stamp_ns)]
        if cmd.mode == "watchdog" and before != "watchdog" and plan is not None:
            out.append(Event(
                stamp_ns=tick.stamp_ns, kind="timeout", source=SERVICE,
                message=f"watchdog: odom {odom.stamp_ns} or plan {plan.stamp_ns} older "
                        f"than {self.cfg.watchdog_s} s at {tick.stamp_ns}: stopping",
                x_m=odom.x_m, y_m=odom.y_m, cell=plan.cell))
        return out

    def on_error(self, tick: Tick, exc: Exception) -> Sequence[msgspec.Struct]:
        # Stop the robot and start the PID afresh; the next tick is computed normally.
        self.controller.reset()
        return [VelocityCommand(stamp_ns=tick.stamp_ns, linear_mps=0.0, angular_radps=0.0)]

    def describe(self) -> str:
        return "lockstep" if self.cfg.lockstep else "realtime"


def main(cfg: ControllerConfig, bus_cfg: BusConfig, *, stop: StopFlag) -> int:
    """Run the controller until ``stop`` is set; returns the exit code."""
    with Bus(bus_cfg, SERVICE) as bus:
        return Node(ControllerService(cfg), bus, lockstep=cfg.lockstep).run(stop)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot controller", description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, default=None,
                   help="controller TOML (default deploy/controller.toml)")
    add_mode_args(p)
    p.add_argument("--lookahead-m", type=float, default=None,
                   help="segment-tracking lookahead (m); 0 aims straight at the waypoint")
    p.add_argument("--max-linear-mps", type=float, default=None)
    p.add_argument("--max-angular-radps", type=float, default=None)
    p.add_argument("--watchdog-s", type=float, default=None,
                   help="zero command when inputs are older than this (simulation s)")
    add_bus_args(p)
    return p


def load(path: Path | None = None, **changes: Any) -> ControllerConfig:
    """The controller's config from ``path`` (default the shipped one), with overrides."""
    return override(service_config(path, "controller.toml", ControllerConfig), **changes)


def _main(args: argparse.Namespace) -> int:
    cfg = load(args.config, lockstep=lockstep_flag(args), lookahead_m=args.lookahead_m,
               max_linear_mps=args.max_linear_mps, max_angular_radps=args.max_angular_radps,
               watchdog_s=args.watchdog_s)
    return main(cfg, bus_config(args), stop=StopFlag().install())


def node(ctx: ThreadContext) -> Node:
    """The controller's node in a process of several services (common.pipeline)."""
    cfg = load(ctx.config_path(), lockstep=ctx.stack.mode == "lockstep")
    return Node(ControllerService(cfg), ctx.bus(), lockstep=cfg.lockstep, announce=False)


def thread(ctx: ThreadContext) -> Callable[[], int]:
    """The controller as a thread of an in-process stack (common.pipeline)."""
    n = node(ctx)
    return ctx.loop(n.bus, n.run)


def cli(argv: list[str] | None = None) -> int:
    """``mazebot controller [--config FILE] [--realtime] [bus flags]``."""
    return run_cli("mazebot controller", _main, parser(), argv)
