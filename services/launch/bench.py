"""``mazebot bench stack``: the whole stack in lockstep on a maze, through the real processes:
simulated time over wall time (startup included), per planner/sensing, repeated."""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import msgspec

from .config import load_stack_config
from .run import StackRun


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench stack", description=__doc__)
    p.add_argument("--maze", default="", help="maze file (default: the seed maze)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--configs", nargs="+", default=["seed:cell", "astar:lidar"],
                   help="planner:sensing pairs")
    a = p.parse_args(argv)
    base = load_stack_config(None)
    print(f"{'planner':<10} {'sensing':<7} {'moves':>5} {'sim s':>7} {'wall s':>7} "
          f"{'x real time':>11}")
    worst = float("inf")
    for pair in a.configs:
        planner, sensing = pair.split(":")
        factors = []
        for _ in range(a.repeat):
            cfg = msgspec.structs.replace(base, maze=a.maze, planner=planner, sensing=sensing,
                                          router="auto", timeout_s=600)
            with tempfile.TemporaryDirectory(prefix="mazebot-bench-") as d:
                stack = StackRun(cfg, Path(d) / "run", quiet=True)
                try:
                    stack.start()
                    stack.watch()
                finally:
                    stack.stop()
                s = stack.finish()
            factors.append(s["realtime_factor"])
            print(f"{planner:<10} {sensing:<7} {s['moves']:>5} {s['sim_time_s']:>7.1f} "
                  f"{s['wall_time_s']:>7.1f} {s['realtime_factor']:>10.1f}x", flush=True)
        worst = min(worst, min(factors))
        print(f"{planner:<10} {sensing:<7} median {statistics.median(factors):.1f}x real time "
              f"over {len(factors)} runs")
    print(f"slowest run: {worst:.1f}x real time (floor 10x)")
    return 0
