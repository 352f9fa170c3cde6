"""``python -m mazebot.services.launch.watch``: follow a running stack from any host until the goal
is reached (exit 0), no path remains, a collision happens or time runs out (exit 1)."""

from __future__ import annotations

import argparse
import sys
import time

from mazebot.common import topics as T
from mazebot.common.bus import Bus, BusConfig, StopFlag, configure_logging
from mazebot.common.messages import Event, Plan


def watch(cfg: BusConfig, *, timeout_s: float, stop: StopFlag) -> int:
    deadline = time.monotonic() + timeout_s
    last: tuple[int, int] | None = None
    with Bus(cfg, "watch", connect_timeout_s=30.0) as bus:
        bus.subscribe(T.EVENTS)
        bus.subscribe(T.PLANNER)
        bus.declare_alive()  # a simulator told to --await watch starts only now
        print("watch ready", flush=True)
        for _, msg in bus.messages(stop):
            if time.monotonic() > deadline:
                print(f"timeout after {timeout_s:g}s", flush=True)
                return 1
            if isinstance(msg, Plan):
                cell = (int(msg.arrived[0]), int(msg.arrived[1]))
                if cell != last:
                    last = cell
                    print(f"t_sim={msg.stamp_ns / 1e9:.1f}s cell {cell}", flush=True)
            elif isinstance(msg, Event) and msg.kind in ("goal_reached", "no_path", "collision"):
                print(f"{msg.kind}: {msg.message}", flush=True)
                return 0 if msg.kind == "goal_reached" else 1
    return 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mazebot.services.launch.watch", description=__doc__)
    p.add_argument("--connect", action="append", required=True)
    p.add_argument("--namespace", default="bot")
    p.add_argument("--timeout", type=float, default=600.0)
    a = p.parse_args(argv)
    configure_logging("WARNING")
    return watch(BusConfig(connect=a.connect, namespace=a.namespace), timeout_s=a.timeout,
                 stop=StopFlag().install())


if __name__ == "__main__":
    sys.exit(main())
