"""The controller node: ``odom`` + ``planner`` in, one ``cmd_vel`` per tick out.

Lockstep (default): tick k is answered once, when ``odom`` k and ``planner`` k have both
arrived, with a ``cmd_vel`` stamped k; a re-sent tick gets the cached answer again.
Realtime: each ``odom`` is answered with the latest plan (zero command before the first plan;
the core's watchdog stops the robot when the plan goes stale). Entering the watchdog stop is
reported once on ``events`` (kind ``timeout``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag
from mazebot.common.config import override
from mazebot.common.lockstep import TickJoiner
from mazebot.common.messages import Event, Odometry, Plan
from mazebot.common.service import (
    add_bus_args,
    add_mode_args,
    bus_config,
    lockstep_flag,
    run_cli,
    service_config,
)

from .core import Command, ControlInputs, Controller, ControllerConfig

log = logging.getLogger("mazebot.controller")

SERVICE = "controller"


def main(cfg: ControllerConfig, bus_cfg: BusConfig, *, stop: StopFlag) -> int:
    """Run the controller until ``stop`` is set; returns the exit code."""
    controller = Controller(cfg)
    joiner = TickJoiner(["odom", "planner"], lockstep=cfg.lockstep, trigger="odom")
    with Bus(bus_cfg, SERVICE) as bus:
        cmd_pub = bus.publisher(T.CMD_VEL)
        event_pub = bus.publisher(T.EVENTS)
        bus.subscribe_many((T.ODOM, T.PLANNER))  # keeps publication order across topics
        bus.declare_alive()
        mode = "lockstep" if cfg.lockstep else "realtime"
        print(f"{SERVICE} ready ({mode}, namespace {bus_cfg.namespace})", flush=True)
        for topic, msg in bus.messages(stop):
            ready = joiner.add(topic.name, msg)
            if ready is None:
                if (not cfg.lockstep and topic is T.ODOM and "planner" not in joiner.latest):
                    cmd = _step(controller, ControlInputs.from_messages(msg.stamp_ns, msg, None))
                    cmd_pub.put(cmd.to_message(msg.stamp_ns))
                continue
            if ready.repeat:
                cmd_pub.put_raw(joiner.cached(ready.stamp_ns))
                continue
            odom: Odometry = ready.inputs["odom"]
            plan: Plan = ready.inputs["planner"]
            before = controller.mode
            cmd = _step(controller, ControlInputs.from_messages(ready.stamp_ns, odom, plan))
            data = cmd_pub.put(cmd.to_message(ready.stamp_ns))
            joiner.answered(ready.stamp_ns, data)
            if cmd.mode == "watchdog" and before != "watchdog":
                event_pub.put(Event(
                    stamp_ns=ready.stamp_ns, kind="timeout", source=SERVICE,
                    message=f"watchdog: odom {odom.stamp_ns} or plan {plan.stamp_ns} older "
                            f"than {cfg.watchdog_s} s at {ready.stamp_ns}: stopping",
                    x_m=odom.x_m, y_m=odom.y_m, cell=plan.cell))
    log.info("stopped; rejected %s", dict(bus.rejected) or "none")
    return 0


def _step(controller: Controller, inputs: ControlInputs) -> Command:
    try:
        return controller.step(inputs)
    except (ValueError, ArithmeticError) as e:  # never expected; stop the robot, carry on
        log.error("controller step failed at %d: %s; sending a zero command", inputs.stamp_ns, e)
        controller.reset()
        return Command(linear_mps=0.0, angular_radps=0.0, mode="watchdog")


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


def _main(args: argparse.Namespace) -> int:
    cfg = service_config(args.config, "controller.toml", ControllerConfig)
    cfg = override(cfg, lockstep=lockstep_flag(args), lookahead_m=args.lookahead_m,
                   max_linear_mps=args.max_linear_mps, max_angular_radps=args.max_angular_radps,
                   watchdog_s=args.watchdog_s)
    return main(cfg, bus_config(args), stop=StopFlag().install())


def cli(argv: list[str] | None = None) -> int:
    """``mazebot controller [--config FILE] [--realtime] [bus flags]``."""
    return run_cli("mazebot controller", _main, parser(), argv)
